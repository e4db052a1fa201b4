# The teacher of the shipped dnav_base (2026-12-18): labels that depend only on what the
# student observes -- the smoothness reference is the vehicle velocity, not the unobserved last
# command, and no route over the whole static map -- on the scenario definitions of then, which
# had no altitude band (the route inflation it did not use and the band pinned as they were).
previous: velocity
route_blocked_cost: 1.0
route_inflation: 0.5
altitude_weight: 0.0
