"""Model configs and the models built from them: Graph-SIM, its baselines, the logistic floor."""
