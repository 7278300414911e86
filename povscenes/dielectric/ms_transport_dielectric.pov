// ms_transport_dielectric.pov -- one step of the successive orders of scattering
// for slabs whose two faces are a refractive-index step (a leaf's cuticle
// against air): POV-Ray refracts, reflects (Fresnel) and totally internally
// reflects every detector ray at the faces, so each ray carries the order-n
// light that reaches it directly and after any number of reflections inside.
//
// Why each ray has its own slab copy and an alternating source.  A tile is one
// leaf (three, one per colour channel) and one propagation direction mu of the
// quadrature.  A ray that measures light travelling in direction +mu runs back
// along it; after a face reflects it, it runs back along light travelling in -mu,
// and so on.  Its legs alternate, but POV-Ray's emission is isotropic, so the
// tile's slab holds two emissions side by side along x: the +mu source on the
// odd legs and the -mu source on the even ones (`LegWidth` = tan(theta) of the
// scene units a leg covers along x, alternating with `gradient x`).  The harness
// places every ray so that its first leg ends at x = 2 LegWidth, on an odd leg.
//
// Rays that measure light inside the slab start in a tiny cavity around their
// origin (no media, no reflection, crossed at normal incidence, so nothing
// bends): POV-Ray decides which media a mesh_camera ray starts in from the
// camera `location`, which is in air, so every ray must enter its slab through
// a surface.  Rays that measure the light leaving the leaf start in air just
// outside a face.  No light source: the sun's beam enters through the
// first-order source, written with its reflections between the faces.
//
// Pixel p of the single image row is ray p.  Numbers come from an include that
// harness/scene/dielectric_transport.py writes from validated floats.
#version 3.7;

#ifndef (TransportInclude) #declare TransportInclude = "transport.inc"; #end
#include TransportInclude  // TileCount, FaceIndex, SourceHeight[], Extinction[][], LegWidth[], SourceOdd[][], SourceEven[][], Ray*[]

#ifndef (RayPitch)          #declare RayPitch = 1.0;          #end  // scene units between the rays' slabs, along z
#ifndef (EmissionSlabDepth) #declare EmissionSlabDepth = 0.5; #end  // scene units, a slab copy along z
#ifndef (RayFaceSize)       #declare RayFaceSize = 1e-7;      #end  // scene units; tiny, so the origin is exact
#ifndef (CavityRadius)      #declare CavityRadius = 1e-6;     #end  // scene units (slab thickness 1): source lost inside it
#ifndef (MaxTraceLevel)     #declare MaxTraceLevel = 256;     #end  // reflections followed per ray (POV-Ray's largest)
#ifndef (MediaIntervals)    #declare MediaIntervals = 100;    #end  // intervals along each leg of a ray
#ifndef (MediaSamples)      #declare MediaSamples = 3;        #end  // samples per interval

global_settings {
  assumed_gamma 1.0
  ambient_light 0
  max_trace_level MaxTraceLevel
  adc_bailout 1e-9  // follow reflections down to 1e-9 of a ray's weight
}
background { rgb 0 }

// The faces: clear, with Fresnel reflection for unpolarised light; what is not
// reflected is transmitted (conserve_energy), refracted by the interiors' ior.
#declare FaceTexture = texture {
  pigment { rgbt 1 }
  finish { ambient 0 diffuse 0 specular 0 reflection { 0, 1 fresnel on } conserve_energy }
}
// The slab copy's ends along x, at the ray's path limit: black, so that the ray
// stops there (a clear end would send near-vertical rays back by total internal
// reflection, for up to MaxTraceLevel more legs of negligible light).
#declare EndTexture = texture {
  pigment { rgb 0 }
  finish { ambient 0 diffuse 0 specular 0 }
}
// The cavity's wall: clear and not reflecting, crossed along its normal.
#declare CavityTexture = texture {
  pigment { rgbt 1 }
  finish { ambient 0 diffuse 0 specular 0 }
}

// A value over height (an emission, or the extinction): entry k holds the rgb
// value at SourceHeight[k], linear between entries and a step where a height
// repeats (the interface of two layers); constant beyond the first and the last
// node, next to the faces.  The gradient is scaled by 2 so that the top face,
// y = 1, maps to 0.5.
#macro HeightProfile(Values, Tile)
  density {
    gradient y scale 2
    density_map {
      #local K = 0;
      #while (K < dimension_size(SourceHeight, 1))
        [SourceHeight[K] / 2 rgb Values[Tile][K]]
        #local K = K + 1;
      #end
    }
  }
#end

#declare TileInterior = array[TileCount];
#declare Tile = 0;
#while (Tile < TileCount)
  #declare TileInterior[Tile] = interior {
    ior FaceIndex
    media {  // extinction over height: one value for a slab, a step between two layers
      method 2 intervals MediaIntervals samples MediaSamples, MediaSamples jitter 0
      absorption rgb 1
      HeightProfile(Extinction, Tile)
    }
    media {  // the odd legs: light travelling in the tile's direction
      method 2 intervals MediaIntervals samples MediaSamples, MediaSamples jitter 0
      emission rgb 1
      HeightProfile(SourceOdd, Tile)
      density { gradient x scale 2 * LegWidth[Tile] density_map { [0 rgb 0] [0.5 rgb 0] [0.5 rgb 1] [1 rgb 1] } }
    }
    media {  // the even legs: light travelling in the mirrored direction
      method 2 intervals MediaIntervals samples MediaSamples, MediaSamples jitter 0
      emission rgb 1
      HeightProfile(SourceEven, Tile)
      density { gradient x scale 2 * LegWidth[Tile] density_map { [0 rgb 1] [0.5 rgb 1] [0.5 rgb 0] [1 rgb 0] } }
    }
  }
  #declare Tile = Tile + 1;
#end

#declare Ray = 0;
#while (Ray < RayCount)
  #declare Z = Ray * RayPitch;
  #declare SlabCopy = intersection {
    plane { y, 1 texture { FaceTexture } }   // the top face
    plane { -y, 0 texture { FaceTexture } }  // the bottom face
    box { <RayXMin[Ray], -1, Z - EmissionSlabDepth / 2>, <RayXMax[Ray], 2, Z + EmissionSlabDepth / 2>
          texture { EndTexture } }
  }
  #if (RayInside[Ray])
    difference {
      object { SlabCopy }
      sphere { RayOrigin[Ray] + <0, 0, Z>, CavityRadius texture { CavityTexture } }
      hollow
      interior { TileInterior[RayTile[Ray]] }
    }
  #else
    object { SlabCopy hollow interior { TileInterior[RayTile[Ray]] } }
  #end
  #declare Ray = Ray + 1;
#end

camera {
  mesh_camera {
    1 0  // one ray per pixel, distribution 0: pixel k <- face k
    mesh {
      #declare Ray = 0;
      #while (Ray < RayCount)
        // one face per ray, normal along the ray (as in ms_transport.pov)
        #declare D = vnormalize(RayDirection[Ray]);
        #declare U = vnormalize(vcross(<0, 0, 1>, D));  // the rays lie in x-y planes
        #declare V = vcross(D, U);
        #declare O = RayOrigin[Ray] + <0, 0, Ray * RayPitch>;
        triangle { O + RayFaceSize * V, O + RayFaceSize * U, O - RayFaceSize * (U + V) }
        #declare Ray = Ray + 1;
      #end
    }
  }
  location <0, 0, 0>  // mesh_camera: z = 0 leaves every ray at its face (z < 0 would move it back along the ray)
  direction <0, 0, 1>
}
