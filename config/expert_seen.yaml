# The DAgger teacher of the corrected scenarios: the vehicle's velocity as its previous choice
# (a label is a function of what the student observes), ExpertConfig's altitude band on (the
# default), and a route round the static obstacles the vehicle has had within sight this
# episode (route_map: seen) instead of the whole static map. On validation seed 100 (50
# episodes) it flies dense_static / medium_dynamic / complex_dynamic 1.00 / 0.94 / 0.76 at
# 2.4 / 1.9 / 1.8 m/s, where the teacher without a route (straight-line progress) stalls
# behind the public code's tall clusters: 0.66 / 0.88 / 0.80 (docs/training.md).
previous: velocity
route_map: seen
