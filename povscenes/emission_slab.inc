// emission_slab.inc -- the interior of one homogeneous leaf slab as a source of
// scattered light: extinction, and an emission whose density follows depth.
// Used by the successive orders of scattering (harness/multiple_scattering.py):
// the order-n scattered radiance is this slab's emission carried through its
// extinction, which POV-Ray integrates along each detector ray.
//
// The slab spans y = 0 (bottom) to y = 1 (top), as in leaf_slab.inc; the boxes
// that carry this interior are written by ms_transport.pov.
//
// Each colour channel carries its own leaf.  The emission profile is a
// `density_map` over `gradient y`: entry k holds the rgb source at height
// SourceHeight[k], and POV-Ray interpolates linearly between entries.  The
// gradient is scaled by 2 so that the top face, y = 1, maps to 0.5 rather than
// wrapping round to 0.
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
