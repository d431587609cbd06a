"""One module per verification signal; each registers itself in ``quality.verify.SIGNALS``."""
