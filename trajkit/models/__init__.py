"""The model zoo: every predictor implements trajkit.models.base.TrajectoryModel and registers by name."""
