"""The speed implementations of the update (fused ensemble backward, written-out policy gradient, compile)."""
