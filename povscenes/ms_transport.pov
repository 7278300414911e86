// ms_transport.pov -- one step of the successive orders of scattering, for a
// batch of leaves: the order-n radiance at depth nodes inside each slab, in
// each direction of a quadrature, from the order-n source the harness writes.
//
// A tile is a leaf slab (three leaves, one per colour channel) emitting the
// order-n source of ONE propagation direction.  An emission slab is isotropic,
// but every ray of a tile travels in that one direction, so the tile gives the
// exact anisotropic answer.  The radiance arriving at height y travelling
// upwards is all the source below y, attenuated on the way: each ray therefore
// gets its own copy of the slab cut off at its node (RayBottom..RayTop) and
// starts just outside it.  (POV-Ray 3.7 decides which media a mesh_camera ray
// starts in from the camera `location`, not from the ray's own origin, so rays
// that start inside a slab would be integrated wrongly.)
//
// No light source: the sun's beam enters through the first-order source.
// Pixel p of the single image row is ray p.  Numbers come from an include
// written by harness/emission_scene.py from validated floats.
#version 3.7;

#ifndef (TransportInclude) #declare TransportInclude = "transport.inc"; #end
#include TransportInclude  // TileCount, SourceHeight[], Extinction[], Source[][], Ray*[]

#ifndef (RayPitch)          #declare RayPitch = 1.0;          #end  // scene units between the rays' slabs, along z
#ifndef (EmissionSlabDepth) #declare EmissionSlabDepth = 0.5; #end  // scene units, a slab copy along z
#ifndef (RayFaceSize)       #declare RayFaceSize = 1e-4;      #end  // scene units; tiny, so the origin is exact

#include "emission_slab.inc"

global_settings { assumed_gamma 1.0 ambient_light 0 max_trace_level 8 }
background { rgb 0 }

#declare TileInterior = array[TileCount];
#declare Tile = 0;
#while (Tile < TileCount)
  #declare TileSource = array[dimension_size(SourceHeight, 1)];
  #declare K = 0;
  #while (K < dimension_size(SourceHeight, 1))
    #declare TileSource[K] = Source[Tile][K];
    #declare K = K + 1;
  #end
  #declare TileInterior[Tile] = EmissionInterior(Extinction[Tile], SourceHeight, TileSource)
  #declare Tile = Tile + 1;
#end

// Each ray's slab copy: wide along x, the direction the rays lean towards, so
// that grazing rays see a horizontally homogeneous slab, and thin along z.
// (Written out, not as macros: POV-Ray re-reads a macro's file on every call,
// which doubled the parse time.)
#declare Ray = 0;
#while (Ray < RayCount)
  box {
    <-RayHalfWidth[Ray], RayBottom[Ray], Ray * RayPitch - EmissionSlabDepth / 2>,
    <RayHalfWidth[Ray], RayTop[Ray], Ray * RayPitch + EmissionSlabDepth / 2>
    pigment { rgbt 1 }
    finish { ambient 0 diffuse 0 specular 0 }
    hollow
    interior { TileInterior[RayTile[Ray]] }
  }
  #declare Ray = Ray + 1;
#end

camera {
  mesh_camera {
    1 0  // one ray per pixel, distribution 0: pixel k <- face k
    mesh {
      #declare Ray = 0;
      #while (Ray < RayCount)
        // one mesh_camera face per ray: with distribution 0 the ray starts at the
        // face's centroid along its normal, and POV-Ray's face normal is
        // (V3 - V1) x (V2 - V1), as for nadir_detector.inc's faces (the oblique
        // rays of tests/test_multiple_scattering.py would see the wrong path
        // length, or nothing, otherwise)
        #declare D = vnormalize(RayDirection[Ray]);
        #declare U = vnormalize(vcross(<0, 0, 1>, D));  // the rays lie in x-y planes
        #declare V = vcross(D, U);                       // U x V = D
        #declare O = RayOrigin[Ray] + <0, 0, Ray * RayPitch>;
        triangle { O + RayFaceSize * V, O + RayFaceSize * U, O - RayFaceSize * (U + V) }
        #declare Ray = Ray + 1;
      #end
    }
  }
  location <0, -1, -1>  // outside every slab: rays start in no media
  direction <0, 0, 1>
}
