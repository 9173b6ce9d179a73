"""One module per ``gpcd`` command; each has ``register(subparsers)``."""
