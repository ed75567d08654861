"""The closed loop: the insertion state machine driven by a state estimate (``state_machine``), one simulated
trial (``trial``), the experiment's configuration (``config``), its plan of models and trials (``plan``), the
paired experiment (``experiment``), its tables and plots (``report``) and the models' replay (``replay``)."""
