"""Room service: the belief of which room the camera sees, for the goal predictor."""
