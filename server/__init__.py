"""The web side of kneetune: FastAPI app, accounts and auth, routes, telemetry streaming, viser scene, CLI."""
