"""MJCF builders and batched MJX models of the cell (hexapods, drilling cell, SIA5F)."""
