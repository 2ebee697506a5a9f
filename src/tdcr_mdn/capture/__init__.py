"""Virtual data collection: the stochastic robot's captures, rendered by virtual RealSense
cameras into .bag files."""
