$schema: "https://json-schema.org/draft/2020-12/schema"
title: tdcr-mdn workflow configuration
description: >
  Validated by workflow/rules/common.smk when Snakemake starts; missing keys take the defaults
  below. Paths are relative to the working directory, or to the repository when not found there.
type: object
additionalProperties: false
properties:
  robot:
    type: string
    default: config/robot.yaml
    description: robot spec (geometry, material, tendon routing), see src/tdcr_mdn/robot/spec.py
  seed:
    type: integer
    minimum: 0
    default: 0
    description: base seed; every stage derives its own seeds from it
  robot_model:
    type: object
    additionalProperties: false
    default: {}
    properties:
      pull_fractions:
        type: array
        minItems: 1
        items: {type: number, exclusiveMinimum: 0, maximum: 1}
        default: [0.25, 0.5, 1.0]
        description: fractions of each tendon's upper displacement limit drawn in the overview
      workspace_samples:
        type: integer
        minimum: 1
        default: 2000
        description: random configurations whose tips show the workspace
  benchmarks:
    type: object
    additionalProperties: false
    default: {}
    properties:
      cosserat:
        type: object
        additionalProperties: false
        default: {}
        properties:
          samples: {type: integer, minimum: 1, default: 10000}
          warmup: {type: integer, minimum: 0, default: 200}
          path_step:
            type: number
            exclusiveMinimum: 0
            default: 0.0005
            description: m per tendon between consecutive configurations of the warm path
