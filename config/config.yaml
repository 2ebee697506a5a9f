# The paper-scale reproduction (Thompson et al., JMRR 2025). `snakemake --cores all` runs it.
# Every key is documented, with its default, in workflow/schemas/config.schema.yaml.
robot: config/robot.yaml
seed: 0

robot_model:
  pull_fractions: [0.25, 0.5, 1.0]
  workspace_samples: 2000

benchmarks:
  cosserat: {samples: 10000, warmup: 200, path_step: 0.0005}
