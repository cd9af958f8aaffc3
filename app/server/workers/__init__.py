"""Background work of the server: solver worker processes and hardware executions."""
