// leaf_two_layer.inc -- a two-layer leaf: two homogeneous slabs of
// leaf_slab.inc (each of unit thickness, its own absorption and scattering
// optical thickness), the upper one (palisade) on top of the lower one (spongy).
// As in leaf_slab.inc a layer of thickness d and coefficients sigma is drawn at
// unit thickness with coefficients sigma * d, so the leaf spans y = 0 to LayerStep + 1.
// Both layers share one Henyey-Greenstein asymmetry (the leaf model's g).
// Needs leaf_slab.inc (the LeafSlab macro) and a light whose shadow rays cross
// both boxes (distant_sun.inc, not sun.inc's parallel light).
// The layers do not touch: a 0.001 gap of empty space lies between them.  Where two
// boxes share a face POV-Ray 3.7 loses the second box's media (measured: T 0.11-0.20
// too high with touching layers, and with a 1e-4 gap; exact to the half-float output
// with 1e-3).  Empty space changes nothing here: the sun and the detectors look along
// the vertical, and nothing in the gap absorbs or scatters.
#ifndef (LayerStep) #declare LayerStep = 1.001; #end  // scene units from the lower layer's bottom to the upper's

// UpperTauA, UpperTauS, LowerTauA, LowerTauS: rgb absorption and scattering
// optical thickness of each layer (unitless).  G: asymmetry, -1 < g < 1.
#macro LeafTwoLayer(UpperTauA, UpperTauS, LowerTauA, LowerTauS, G)
  union {
    object { LeafSlab(LowerTauA, LowerTauS, G) }                            // y = 0 .. 1
    object { LeafSlab(UpperTauA, UpperTauS, G) translate <0, LayerStep, 0> } // y = LayerStep .. LayerStep + 1 (unit thickness)
  }
#end
