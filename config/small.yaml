# A small run for tests and quick looks (seconds):
#   snakemake --cores all --configfile config/small.yaml
robot: config/robot.yaml
seed: 0

robot_model:
  pull_fractions: [0.5, 1.0]
  workspace_samples: 100

benchmarks:
  cosserat: {samples: 300, warmup: 20, path_step: 0.0005}
