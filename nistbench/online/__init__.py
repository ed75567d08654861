"""The closed loop: the insertion state machine driven by a state estimate (``state_machine``), one simulated
trial (``trial``), the paired experiment (``experiment``) and its tables and plots (``report``)."""
