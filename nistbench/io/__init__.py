"""Data sources besides the simulator that write recordings through the Recorder (the simulator, the default
source, is ``nistbench.sim``): the scripted stand-in (``scripted``) and ROS bags (``bag``, ``nistbench import``,
with its topic map ``bagmap``, TF lookups ``tf`` and the topics it copies unchanged, ``extras``)."""
