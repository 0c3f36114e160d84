"""Adapters: read and write blocks from files and other programs (no solver internals)."""
