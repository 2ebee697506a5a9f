"""The mixture density network: tendon displacements to a 3-D Gaussian mixture over the robot's
geometry (model, loss, training, model folders, mode-collapse checks)."""
