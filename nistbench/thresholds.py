"""The hand-tuned thresholds of the paper's insertion primitives that both the controller and an estimator read:
the tared axial force that ends MakeContact and the drop below the contact height that ends Search (SI units).

The simulator's open-loop policy (``nistbench.sim.policy.PolicyConfig``) takes them as its defaults and the Manual
estimator (``nistbench.estimation.manual``) as its own, so the two cannot drift apart, and no estimator imports
the simulator to read them.
"""

from __future__ import annotations

CONTACT_FORCE_N = 1.5  # MakeContact ends when the tared axial force exceeds this
DROP_THRESHOLD_M = 0.0005  # Search ends when the tip falls this far below the contact height
