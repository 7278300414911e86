// white_reflector.inc -- the reflectance white reference: an ideal Lambertian
// reflector of albedo 1, a disc in the plane y = 1 (the leaf's lit face).
// POV-Ray's `diffuse 1` returns irradiance * cos(incidence), which is pi times
// the Lambertian radiance; leaf media are calibrated to the same convention.
#ifndef (LeafWidth) #declare LeafWidth = 0.8; #end  // scene units

#declare WhiteReflector =
  disc {
    <0, 1, 0>, y, LeafWidth / 2
    pigment { rgb 1 }
    finish { ambient 0 emission 0 diffuse 1 specular 0 phong 0 brilliance 1 }
  }
