"""ROS bags in: ``nistbench import`` writes the streams of ROS bags (ROS 1, rosbag2 MCAP, rosbag2 SQLite3) as runs
of a dataset through the Recorder (the other source of datasets, the simulator and its scripted stand-in, is
``nistbench.sim``). Its modules, each one concern:

* ``bagmap``: the topic map, which topic of a bag feeds which stream;
* ``bagfile``: a bag on disk: its kind, opening it, its topics, the run id its name gives, the line for a bag that
  is not a nistbench run;
* ``messages``: fields of a decoded message: its header stamp, a vector, its sample time;
* ``bagdata``: what the first pass over a bag holds (samples, times, damage, a run's span and part);
* ``tf``: the bag's TF tree and lookups in it;
* ``reading``: the first pass: every stream of the whole bag read and checked;
* ``runs``: the runs cut from a bag: their spans and samples;
* ``images``: an image message as colour JPEG;
* ``extras``: the topics copied unchanged as extra channels, and reading them back;
* ``writing``: the second pass: one run written through the Recorder, its notes and source config;
* ``importer``: ``nistbench import`` of bags into a dataset folder, and its import record;
* ``suggest``: a topic map suggested for a bag.
"""
