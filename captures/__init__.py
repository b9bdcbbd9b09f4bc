"""MCAP captures of TETRA-DS V traffic: the layout, a recorder, an importer and replay."""
