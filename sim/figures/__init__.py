"""The scripts that draw the README's figures and tables, beside the figures they write."""
