// leaf_slab.inc -- one homogeneous leaf slab: a box of absorbing and scattering
// particles (HyperBlend's leaf), of unit thickness between y = 0 and y = 1.
// For a homogeneous plane-parallel slab, reflectance and transmittance depend
// only on the optical thicknesses, so a leaf of thickness d and coefficients
// sigma (1/length) is drawn at unit thickness with coefficients sigma * d.
//
// Calibration (POV-Ray 3.7 media code, checked by tests/test_calibration.py):
// POV-Ray's phase function is 4*pi times the normalised one, and a `diffuse 1`
// white returns irradiance * cos, i.e. pi times its Lambertian radiance.  A raw
// leaf/white ratio would be 4x the physical reflectance factor.  The scattering
// colour is therefore sigma_s / 4, and `extinction 4` restores the extinction
// that scattering causes to sigma_s.
//
// Each colour channel carries its own leaf: absorption and scattering are rgb
// optical thicknesses.  POV-Ray's Henyey-Greenstein `eccentricity` is a scalar,
// so the three leaves of a tile share one asymmetry.  (Three media with
// different eccentricities in one interior do not stay apart by channel: POV-Ray
// 3.7 mixes their phase functions into every channel.)
#ifndef (LeafWidth)      #declare LeafWidth = 0.8;     #end  // scene units, lateral size of a tile
#ifndef (MediaMethod)    #declare MediaMethod = 2;      #end  // POV-Ray sampling method
#ifndef (MediaIntervals) #declare MediaIntervals = 100; #end  // intervals along each ray
#ifndef (MediaSamples)   #declare MediaSamples = 3;     #end  // samples per interval (min = max)
#ifndef (MediaAALevel)   #declare MediaAALevel = 1;     #end  // method 3 subdivision depth (>= 1)

// TauA, TauS: rgb absorption and scattering optical thickness (unitless).
// G: Henyey-Greenstein asymmetry (mean scattering cosine), -1 < g < 1.
#macro LeafSlab(TauA, TauS, G)
  box {
    <-LeafWidth / 2, 0, -LeafWidth / 2>, <LeafWidth / 2, 1, LeafWidth / 2>
    pigment { rgbt 1 }                  // fully transparent boundary: index-matched
    finish { ambient 0 diffuse 0 specular 0 }
    hollow
    interior {
      media {
        method MediaMethod
        intervals MediaIntervals
        samples MediaSamples, MediaSamples
        #if (MediaMethod = 3) aa_level MediaAALevel aa_threshold 1e-9 #end  // always subdivide
        jitter 0  // deterministic sampling: renders repeat to the bit
        absorption rgb TauA
        scattering { 5, rgb TauS / 4 eccentricity G extinction 4 }  // 5 = Henyey-Greenstein
      }
    }
  }
#end
