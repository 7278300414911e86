"""One module per physical operation: phase function, quadrature, plate optics, single scattering, adding-doubling, slab tables."""
