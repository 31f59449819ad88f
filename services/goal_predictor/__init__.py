"""Goal-predictor service: the long-term goal from the semantic map (FBE until a model is set)."""
