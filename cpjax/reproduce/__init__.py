"""What is left of the reproductions here: their figures (:mod:`.figures`); the studies
themselves live in :mod:`cpjax.studies`."""
