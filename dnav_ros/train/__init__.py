"""Training of the D-Nav policy in the dnav_ros simulator: DAgger from the privileged expert and
PPO with skrl (Sec. III.F), on one process or N ranks."""

# Before anything imports skrl: it must not open the process group itself (see the module).
from dnav_ros.train import distributed as distributed
