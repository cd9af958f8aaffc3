"""The bundled example scenarios, installed as package data `app.examples` (see app/resources.py)."""
