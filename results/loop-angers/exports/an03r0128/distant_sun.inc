// distant_sun.inc -- the sun of an exported two-layer leaf: a point light far
// straight above, instead of sun.inc's `parallel` light.
// POV-Ray 3.7 attenuates a parallel light's shadow rays only in the media they
// start in: the lower of two stacked media boxes was lit as if the upper one
// were not there (measured: two stacked halves of a slab rendered T 0.626
// instead of 0.402).  A point light's shadow rays are attenuated through every
// box they cross; at SunHeight above a tile of width 0.8 its rays lean at most
// 4e-4 rad from the vertical (a relative change of 1e-7 in irradiance and path
// length, far below the half-float output's 4.9e-4), and POV-Ray light sources
// do not fade with distance unless told to.
#ifndef (SunIrradiance) #declare SunIrradiance = 1.0; #end  // arbitrary units, on a plane normal to the beam
#ifndef (SunHeight)     #declare SunHeight = 1000;    #end  // scene units above the leaf plane

light_source {
  <0, SunHeight, 0>      // straight above the leaf tile at the origin
  color rgb SunIrradiance
}
