// emission_slab.inc -- one homogeneous leaf slab as a source of scattered light:
// a box of extinction that emits, with an emission density that follows depth.
// Used by the successive orders of scattering (harness/multiple_scattering.py):
// the order-n scattered radiance is this slab's emission carried through its
// extinction, which POV-Ray integrates along each detector ray.
//
// The slab spans y = 0 (bottom) to y = 1 (top), as in leaf_slab.inc.  It is
// wide along x (the direction the detector rays lean towards) so that rays at
// grazing angles see a horizontally homogeneous slab, and thin along z.
//
// Each colour channel carries its own leaf.  The emission profile is a
// `density_map` over `gradient y`: entry k holds the rgb source at height
// SourceHeight[k], and POV-Ray interpolates linearly between entries.  The
// gradient is scaled by 2 so that the top face, y = 1, maps to 0.5 rather than
// wrapping round to 0.
#ifndef (EmissionSlabDepth)  #declare EmissionSlabDepth = 0.5; #end  // scene units along z
#ifndef (MediaIntervals)     #declare MediaIntervals = 100;    #end  // intervals along each ray
#ifndef (MediaSamples)       #declare MediaSamples = 3;        #end  // samples per interval

// Extinction: rgb extinction coefficient, 1/(slab thickness).
// Heights: array of SourceCount heights (0..1, increasing, first 0, last 1).
// Source: array of SourceCount rgb emissions, radiance per unit path length.
#macro EmissionInterior(Extinction, Heights, Source)
    interior {
      media {
        method 2 intervals MediaIntervals samples MediaSamples, MediaSamples jitter 0
        absorption rgb Extinction
        // An explicit constant density: without it POV-Ray 3.7 integrated the
        // emission of the next media wrongly (35% low at optical depth 10).
        density { rgb 1 }
      }
      media {
        method 2 intervals MediaIntervals samples MediaSamples, MediaSamples jitter 0
        emission rgb 1
        density {
          gradient y scale 2
          density_map {
            #local K = 0;
            #while (K < dimension_size(Heights, 1))
              [Heights[K] / 2 rgb Source[K]]
              #local K = K + 1;
            #end
          }
        }
      }
    }
#end

// The part of a slab between heights Bottom and Top (0 <= Bottom < Top <= 1),
// HalfWidth scene units from the tile's axis to its x faces, with an interior
// from EmissionInterior.
#macro EmissionSlab(SlabInterior, Bottom, Top, HalfWidth)
  box {
    <-HalfWidth, Bottom, -EmissionSlabDepth / 2>, <HalfWidth, Top, EmissionSlabDepth / 2>
    pigment { rgbt 1 }                  // fully transparent boundary: index-matched
    finish { ambient 0 diffuse 0 specular 0 }
    hollow
    interior { SlabInterior }
  }
#end
