"""Zenoh session helpers: the only place besides the node modules and tools that opens sessions."""
