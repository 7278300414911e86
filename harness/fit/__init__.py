"""Fitting R and T: the per-wavelength HyperBlend inversion, parameter surfaces, the PROSPECT-D anchor, the reproduction."""
