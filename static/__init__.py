"""The web console's files, installed as package data `app.static` (see app/resources.py)."""
