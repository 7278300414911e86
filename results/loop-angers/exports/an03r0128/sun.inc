// sun.inc -- the collimated "sun" of the leaf measurement set-up.
// A parallel light straight down (normal incidence on the leaf plane y = const).
// A light source is never seen by a camera ray, so the unscattered beam is not
// counted, as in HyperBlend's Blender scene.  Its colour is the irradiance on a
// plane normal to the beam, in arbitrary units; 1 keeps the white references
// near 1.0, where the half-float EXR output is most precise in absolute terms.
#ifndef (SunIrradiance) #declare SunIrradiance = 1.0; #end  // arbitrary units
#ifndef (SunHeight)     #declare SunHeight = 1000;    #end  // scene units, above every object

light_source {
  <0, SunHeight, 0>
  color rgb SunIrradiance
  parallel
  point_at <0, 0, 0>
}
