"""State and parameter estimation: moving horizon estimation and Kalman-filter baselines (to come)."""
