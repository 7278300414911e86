"""POV-Ray leaf optics harness: scenes -> renders -> calibrated reflectance and transmittance."""

__version__ = "0.1.0"
