"""Project foundation: settings, CLI, compose file, and the real PostgreSQL / Redis servers."""

from __future__ import annotations

import subprocess
import sys
import uuid

import pytest
import yaml
from kombu import Connection, Exchange, Queue
from sqlalchemy import text

from services.jobs.db import make_engine
from services.settings import Settings
from tests.conftest import ROOT


def test_settings_read_prefixed_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MONTESCAN_MAX_POINTS", "1234")
    monkeypatch.setenv("MONTESCAN_DATABASE_URL", "postgresql+psycopg://u@h/db")
    settings = Settings()
    assert settings.max_points == 1234
    assert settings.resolved_database_url() == "postgresql+psycopg://u@h/db"


def test_settings_embedded_defaults_need_no_server(tmp_path) -> None:
    settings = Settings(storage_dir=tmp_path)
    assert settings.resolved_database_url().startswith("sqlite:///")
    assert settings.resolved_broker_url() == "filesystem://"


def test_cli_info_runs_as_console_script() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "cli.main", "info"], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert '"torch": "2.13.0' in out.stdout


def test_cli_without_command_prints_help_and_fails() -> None:
    out = subprocess.run([sys.executable, "-m", "cli.main"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    assert "usage: montescan" in out.stdout


def test_docker_compose_is_consistent_with_settings() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert set(services) == {"api", "worker", "redis", "postgres"}
    assert all("healthcheck" in spec for spec in services.values())
    assert services["api"]["command"][:2] == ["montescan", "serve"]
    assert services["worker"]["command"][:2] == ["montescan", "worker"]
    fields = {f"MONTESCAN_{name.upper()}" for name in Settings.model_fields}
    for name in ("api", "worker"):
        assert set(services[name]["environment"]) <= fields
    assert services["api"]["environment"]["MONTESCAN_BROKER_URL"].startswith("redis://redis:")
    assert services["api"]["environment"]["MONTESCAN_DATABASE_URL"].startswith("postgresql+psycopg://")


@pytest.mark.postgres
def test_postgres_round_trip(postgres_url: str) -> None:
    engine = make_engine(postgres_url)
    table = f"montescan_probe_{uuid.uuid4().hex[:8]}"
    with engine.begin() as conn:
        conn.execute(text(f"CREATE TABLE {table} (id int primary key, name text)"))
        conn.execute(text(f"INSERT INTO {table} VALUES (1, 'floor')"))
        assert conn.execute(text(f"SELECT name FROM {table}")).scalar_one() == "floor"
        conn.execute(text(f"DROP TABLE {table}"))


def test_sqlite_engine_uses_wal(tmp_path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'db.sqlite3'}")
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar_one() == "wal"


@pytest.mark.redis
def test_redis_broker_round_trip(redis_url: str) -> None:
    name = f"montescan-probe-{uuid.uuid4().hex[:8]}"
    queue = Queue(name, Exchange(name), routing_key=name)
    with Connection(redis_url) as conn:
        producer = conn.Producer()
        producer.publish({"job": 7}, exchange=queue.exchange, routing_key=name, declare=[queue])
        message = queue(conn.channel()).get(no_ack=True)
        assert message is not None and message.payload == {"job": 7}
        queue(conn.channel()).delete()
