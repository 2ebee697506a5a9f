"""tdcr-mdn: uncertainty-aware kinematics of tendon-driven continuum robots.

Packages by domain: ``robot`` (specs and the Cosserat rod model), ``figures`` (plots); later
stages add capture, ingestion, the mixture density network, planning and inverse kinematics.
"""

__version__ = "0.1.0"
