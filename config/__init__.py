"""Example configurations, installed as the package data ``gpcd.configs``."""
