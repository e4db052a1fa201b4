"""PPO training of the D-Nav policy in the dnav_ros simulator (Sec. III.F), with skrl."""
