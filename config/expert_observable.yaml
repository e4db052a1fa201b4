# A teacher whose labels depend only on what the student observes: the smoothness reference is
# the vehicle velocity (not the unobserved last command) and no route over the whole static map.
previous: velocity
route_blocked_cost: 1.0
