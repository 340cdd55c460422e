"""The HTTP API: one router per concern, assembled by :func:`app.server.app.create_app`."""
