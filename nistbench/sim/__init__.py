"""MuJoCo simulation of the paper's eight insertion tasks on the NIST ATB1: the default data source.

``scene`` (MJCF of a task of ``nistbench.tasks``), ``plant`` (physics, sensors, camera), ``policy`` (the open-loop
primitives), ``truth`` (geometric ground truth), ``run`` (one recorded run), ``dataset`` (a dataset from its
definition file), ``pretraining`` (the SimCLR backbone's pretraining runs) and ``scripted`` (a kinematic stand-in
without physics). MuJoCo is imported only when a plant is built, after ``gl`` chose a headless backend.
"""
