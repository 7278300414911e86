"""Readers: measured spectra (csvy, CSV, TXT, TOML), parameter CSV files, OpenEXR images, PROSPECT-D target sets."""
