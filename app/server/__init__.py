"""The operator console: FastAPI service, durable store, approval workflow and web console."""
