# The software every rule runs with, for `snakemake --use-conda` (e.g. on a cluster without
# the project's virtual environment). The default runs use the environment that ./reproduce.sh
# sets up from the same pins; pip reads these paths relative to this file.
name: tdcr-mdn
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.lock
      - -e ../..
