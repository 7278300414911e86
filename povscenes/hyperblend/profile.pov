// profile.pov -- HyperBlend's reference set-up (Riihiaho et al. 2022), as closely as
// POV-Ray 3.7 allows: one leaf or one white reference, one camera, the sun and the
// world light.  Rendered once per (target, camera side) by harness.hyperblend_profile;
// every switch below is a number in profile.inc, written from validated values.
//
// Lengths are in leaf thicknesses: HyperBlend's leaf is 2 x 2 x 0.002 scene units
// with its cameras 2.5 units from its centre, which is the same picture as a
// 1000-wide, 1-thick leaf seen from 1250 (optics depend on optical depths and angles).
#version 3.7;

#ifndef (ProfileInclude) #declare ProfileInclude = "profile.inc"; #end
#include ProfileInclude  // Target, CameraSide, TauA, TauS, G and the profile switches

#ifndef (LeafWidth)      #declare LeafWidth = 1000; #end       // leaf thicknesses (2 / 0.002)
#ifndef (CameraDistance) #declare CameraDistance = 1250; #end  // leaf thicknesses from the leaf centre (2.5 / 0.002)

#include "leaf_slab.inc"
#include "white_reflector.inc"
#include "white_transmitter.inc"
#include "rough_white.inc"
#include "sky.inc"
#include "profile_camera.inc"

global_settings { assumed_gamma 1.0 ambient_light 0 max_trace_level 8 }
background { rgb 0 }

#switch (Target)
  #case (0) object { LeafSlab(TauA, TauS, G) } #break                        // the leaf, faces y = 0 and 1
  #case (1) #if (UseRoughWhite) object { RoughWhite } #else object { WhiteReflector } #end #break
  #case (2) object { WhiteTransmitter } #break
#end

ProfileCamera(CameraSide)
