"""Data sources besides the simulator that write recordings through the Recorder (the simulator, the default
source, is ``nistbench.sim``)."""
