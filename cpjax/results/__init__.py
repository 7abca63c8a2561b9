"""A study's results as files: the one ``metrics.json`` schema (:mod:`.schema`)."""
