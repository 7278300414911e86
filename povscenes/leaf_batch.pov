// leaf_batch.pov -- HyperBlend's leaf measurement set-up for a batch of leaves,
// with POV-Ray media, in one render.
//
// Every leaf slab (three per tile: one per colour channel) and the two white
// references sit on their own tile of a grid in the x-z plane.  The sun shines
// straight down; a mesh_camera has two faces per tile, one above looking down
// (reflectance) and one below looking up (transmittance), so pixel 2i is the
// reflectance view and pixel 2i+1 the transmittance view of tile i.  The
// last two tiles are the reflectance and the transmittance white references.
// Rays run along the tile's axis and the sun is collimated along it too, so
// tiles never see each other (tests/test_batch.py).
//
// Numbers come from an include written by the harness (harness/scene.py) from
// validated floats: BatchInclude names it (default "batch.inc").
#version 3.7;

#ifndef (BatchInclude) #declare BatchInclude = "batch.inc"; #end
#include BatchInclude      // TileCount, AbsorptionDepth[], ScatteringDepth[], Asymmetry[], media quality

#ifndef (TilePitch)   #declare TilePitch = 1.0;  #end  // scene units between tile centres
#ifndef (DetectorGap) #declare DetectorGap = 0.1; #end  // scene units from a face to the slab

#include "sun.inc"
#include "leaf_slab.inc"
#include "white_reflector.inc"
#include "white_transmitter.inc"
#include "nadir_detector.inc"

global_settings { assumed_gamma 1.0 ambient_light 0 max_trace_level 8 }
background { rgb 0 }

#declare TotalTiles = TileCount + 2;
#declare GridColumns = ceil(sqrt(TotalTiles));
#macro TileCentre(I)
  <mod(I, GridColumns) * TilePitch, 0, div(I, GridColumns) * TilePitch>
#end

#declare Tile = 0;
#while (Tile < TileCount)
  object { LeafSlab(AbsorptionDepth[Tile], ScatteringDepth[Tile], Asymmetry[Tile]) translate TileCentre(Tile) }
  #declare Tile = Tile + 1;
#end
object { WhiteReflector   translate TileCentre(TileCount) }
object { WhiteTransmitter translate TileCentre(TileCount + 1) }

camera {
  mesh_camera {
    1 0  // one ray per pixel, distribution 0: pixel k <- face k
    mesh {
      #declare Tile = 0;
      #while (Tile < TotalTiles)
        DetectorFace(TileCentre(Tile) + <0, 1 + DetectorGap, 0>, true)
        DetectorFace(TileCentre(Tile) - <0, DetectorGap, 0>, false)
        #declare Tile = Tile + 1;
      #end
    }
  }
  location <0, 0, 0>   // rays start on the faces themselves
  direction <0, 0, 1>  // along the face normals
}
