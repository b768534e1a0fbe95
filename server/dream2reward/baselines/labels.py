"""The progress baseline's training options and their ranges, apart from the network (so the
command line can name them without loading torch)."""

LABELS = ("time", "success", "done")
MAX_REWIND_COST = 10.0  # `rewind_cost` c in [0, 10]
MAX_MISMATCH_P = 0.9  # `Mismatch.p` in [0, 0.9]: some matched pairs must remain to learn from
