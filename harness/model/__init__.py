"""Types every stage shares: LeafParams, results, biochemistry, HyperBlend parameterisations, PROSPECT coefficients, spectral regions."""
