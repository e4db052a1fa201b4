# A DAgger teacher whose route round static clutter uses only the static obstacles within the
# vehicle's visible radius now (route_map: visible), so that what a label reacts to is in the
# student's own view; otherwise as config/expert_seen.yaml (the vehicle's velocity as its
# previous choice, the altitude band on).
previous: velocity
route_map: visible
