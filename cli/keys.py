"""``montescan keys``: create, list and revoke API keys (only a hash of each key is stored)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("keys", help="manage API keys")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    create = actions.add_parser("create", help="create a key; prints it once with its webhook secret")
    create.add_argument("--name", default="default", help="who or what the key is for")
    actions.add_parser("list", help="list keys (ids and names, never secrets)")
    revoke = actions.add_parser("revoke", help="revoke a key by id")
    revoke.add_argument("key_id")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from services.jobs.store import JobStore
    from services.settings import get_settings

    settings = get_settings()
    settings.storage_dir.mkdir(parents=True, exist_ok=True)
    store = JobStore.from_url(settings.resolved_database_url())
    store.create_schema()
    if args.action == "create":
        key, token = store.create_key(args.name)
        print(f"key id:         {key.id}")
        print(f"api key:        {token}")
        print(f"webhook secret: {key.webhook_secret}")
        print("Store the API key now: it is not shown again (only its hash is kept).")
        return 0
    if args.action == "list":
        for key in store.list_keys():
            state = f"revoked {key.revoked_at:%Y-%m-%d %H:%M}" if key.revoked_at else "active"
            print(f"{key.id}  {key.created_at:%Y-%m-%d %H:%M}  {state:<22}  {key.name}")
        return 0
    if store.revoke_key(args.key_id):
        print(f"revoked {args.key_id}")
        return 0
    print(f"no active key {args.key_id}")
    return 1
