# The observable teacher of the corrected scenarios: its labels depend on what the student
# observes (the vehicle's velocity as its previous choice, no costly route over the whole
# static map it cannot see), with ExpertConfig's altitude band on (the default). Along
# dnav_base's own flights it disagrees with it less and reverses its labels less than the
# route teacher of config/expert_teacher.yaml (docs/training.md).
previous: velocity
route_blocked_cost: 1.0
