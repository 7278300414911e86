// exported_leaf.pov -- one fitted leaf, one wavelength band per animation frame
// (copied as leaf.pov into a folder written by harness/scene/export.py; the
// includes of povscenes/ and povscenes/export/ are copied beside it).
//
// HyperBlend's measurement set-up with POV-Ray media, as leaf_batch.pov for a
// single leaf: the leaf tile (one slab, or two stacked slabs), the reflectance
// white and the transmittance white sit on three tiles along x; the sun shines
// straight down; a mesh_camera casts one ray per face, so the image is one row
// of six pixels: 0 leaf from above, 1 leaf from below, 2 white reflector from
// above, 5 white transmitter from below (3 and 4 are black).  Reflectance factor
// R = pixel 0 / pixel 2, transmittance factor T = pixel 1 / pixel 5, at nadir,
// first order of scattering only (POV-Ray's media scatter once).
//
// The numbers come from bands.inc (validated floats written by the harness).
// The band is the animation frame (leaf.ini: Initial_Frame=1, Final_Frame=BandCount),
// or Declare=Band=k on the command line; a plain render of this file is band 1.
#version 3.7;

#include "bands.inc"  // BandCount, LayerCount, BandWavelength[], AbsorptionDepth[][], ScatteringDepth[][], Asymmetry

#ifndef (Band) #declare Band = max(frame_number, 1); #end  // 1-based band index (unitless)
#if (Band < 1 | Band > BandCount)
  #error concat("Band ", str(Band, 0, 0), " outside 1..", str(BandCount, 0, 0))
#end
#ifndef (TilePitch)   #declare TilePitch = 1.0;  #end  // scene units between tile centres along x
#ifndef (DetectorGap) #declare DetectorGap = 0.1; #end  // scene units from a detector face to the leaf or white

#include "leaf_slab.inc"
#if (LayerCount = 2)
  #include "leaf_two_layer.inc"
  #include "distant_sun.inc"
  #declare LeafTop = LayerStep + 1;  // scene units: the upper layer's top face
#else
  #include "sun.inc"
  #declare LeafTop = 1;  // scene units: the slab's top face
#end
#include "white_reflector.inc"
#include "white_transmitter.inc"
#include "nadir_detector.inc"

global_settings {
  assumed_gamma 1.0    // linear output: pixel values are radiances, not display colours
  ambient_light 0      // no light but the sun's
  max_trace_level 8    // rays cross at most the leaf's boxes and a white
}
background { rgb 0 }   // nothing behind the leaf: rays that miss every object count 0

#debug concat("band ", str(Band, 0, 0), " of ", str(BandCount, 0, 0), ": ",
              str(BandWavelength[Band - 1], 0, 3), " nm\n")

#declare I = Band - 1;  // array index of the band (0-based)
#if (LayerCount = 2)
  object { LeafTwoLayer(AbsorptionDepth[I][0], ScatteringDepth[I][0], AbsorptionDepth[I][1],
                        ScatteringDepth[I][1], Asymmetry) }
#else
  object { LeafSlab(AbsorptionDepth[I][0], ScatteringDepth[I][0], Asymmetry) }
#end
object { WhiteReflector   translate <TilePitch, 0, 0> }
object { WhiteTransmitter translate <2 * TilePitch, 0, 0> }

camera {
  mesh_camera {
    1 0  // one ray per pixel, distribution 0: pixel k <- face k
    mesh {
      DetectorFace(<0, LeafTop + DetectorGap, 0>, true)           // pixel 0: leaf, reflectance
      DetectorFace(<0, -DetectorGap, 0>, false)                   // pixel 1: leaf, transmittance
      DetectorFace(<TilePitch, 1 + DetectorGap, 0>, true)         // pixel 2: white reflector
      DetectorFace(<TilePitch, -DetectorGap, 0>, false)           // pixel 3: below the reflector (not used)
      DetectorFace(<2 * TilePitch, 1 + DetectorGap, 0>, true)     // pixel 4: above the transmitter (not used)
      DetectorFace(<2 * TilePitch, -DetectorGap, 0>, false)       // pixel 5: white transmitter
    }
  }
  location <0, 0, 0>   // rays start on the faces themselves
  direction <0, 0, 1>  // along the face normals
}
