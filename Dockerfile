FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY api api
COPY workers workers
COPY services services
COPY models models
COPY cli cli
RUN pip install --no-cache-dir -c constraints.txt --extra-index-url https://download.pytorch.org/whl/cpu .
ENV MONTESCAN_STORAGE_DIR=/data
EXPOSE 8000
CMD ["montescan", "serve", "--api-only", "--host", "0.0.0.0"]
