"""Data sources that write recordings through the Recorder (the simulator lands in ``nistbench.sim``)."""
