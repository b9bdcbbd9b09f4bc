"""The live pages of runs, read from the results database: `--web` on check and fuzz (a child
process serving them while the run goes on) and `tetra-conform web` for past runs."""
