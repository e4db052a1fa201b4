# The recipe of every trained row of docs/results.md. `dnav benchmark --train ROW` runs these
# stages for the row's variant, each a `dnav train` run of these TrainConfig fields: the first
# from a freshly initialised network, the mission stage from the first one's student. A
# relative `expert` or `randomise` path is read from this file's folder. Changing what a stage learns here
# changes every row: the runs trained otherwise are refused until their folders are deleted.

# Stage 1: DAgger from the privileged expert over the four Table I scenarios and projectile at
# once (64 envs each), each training episode's vehicle, sensor and odometry error drawn from
# randomise.yaml, the expert flying a share of the episodes that decays to 0 over the first
# 300 k labels. 12,000 steps x 320 envs = 3.84 M labels.
imitate:
  stage: imitate
  scenario: dense_static,simple_dynamic,medium_dynamic,complex_dynamic,projectile
  envs: 320
  timesteps: 12000
  seed: 7
  threads: 1
  dagger_beta_labels: 300000
  dagger_updates_per_label: 2.0
  dagger_learning_rate: 2.0e-4
  expert: expert_teacher.yaml
  randomise: randomise.yaml
  dagger_near_weight: 4.0
  dagger_near_distance: 1.5

# Stage 2, Table II's rows only (Sec. III.F): PPO with R_func on ring_crossing, from the
# stage-1 student. The critic learns alone for the first 320 steps (82 k env-steps) so that
# its first advantages do not wreck the distilled actor; a lower learning rate than stage 1's
# paper value for the same reason; exploration at the student's imitation error (0.15 of v_max
# per axis), not at the untrained std a DAgger student carries. 4,000 steps x 256 envs =
# 1.02 M env-steps.
mission:
  stage: mission
  envs: 256
  timesteps: 4000
  seed: 11
  threads: 1
  sim_workers: 2
  learning_rate: 1.0e-4
  value_clip: 10.0
  critic_warmup_steps: 320
  exploration_std: 0.15
