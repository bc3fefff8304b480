"""``graphsim demo``: simulate a short scene, annotate it, summarise."""
