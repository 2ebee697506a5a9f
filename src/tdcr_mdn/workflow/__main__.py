"""``python -m tdcr_mdn.workflow SNAKEMAKE [ARGS]``: ``./reproduce.sh``'s launcher."""

import sys

from tdcr_mdn.workflow.launch import main

sys.exit(main())
