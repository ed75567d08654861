"""The closed loop (issue 7, in progress): the insertion state machine driven by a state estimate."""
