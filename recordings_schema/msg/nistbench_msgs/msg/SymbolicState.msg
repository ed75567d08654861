# Symbolic state at header.stamp (ground truth in simulated runs; estimator output elsewhere).
std_msgs/Header header
# One of the domain's states (FREE, ONSURFACE, SEARCHING, ALIGNED, INSERTED, FULLYINSERTED, FALLEN, ...).
string state
# Value of every predicate of the domain, in the domain's order.
string[] predicate_names
bool[] predicate_values
# Geometric quantities the state was computed from, SI units named in the name (e.g. "depth_m").
string[] measure_names
float64[] measure_values
