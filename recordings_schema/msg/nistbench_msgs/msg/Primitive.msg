# The controller primitive that is active from header.stamp on.
# Written when the primitive changes (or its parameters do).
std_msgs/Header header
# Primitive name, one of the domain's actions (Prepare, MakeContact, Search, Insert, ...).
string name
# Counter of primitive activations in this run, starting at 0.
uint32 index
# Primitive parameters, SI units named in the parameter (e.g. "force_threshold_n").
string[] param_names
float64[] param_values
