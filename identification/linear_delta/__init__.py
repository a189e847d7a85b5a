"""The linear delta printer, a client of the core: its firmware export."""
