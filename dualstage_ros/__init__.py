"""dualstage_ros."""
