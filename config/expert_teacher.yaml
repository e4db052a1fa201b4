# DAgger's teacher: ExpertConfig's defaults (visible radius = the student's sensing radius, the
# route around the static map), with the smoothness reference the vehicle's velocity, which
# the student observes, instead of the last command, which it does not. Dropping the route as
# well (route_blocked_cost 1) left a teacher that stalls behind static clusters: dense_static
# 0.66 against 0.96 with it (50 validation episodes, the corrected scenarios).
previous: velocity
