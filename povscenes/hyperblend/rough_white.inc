// rough_white.inc -- HyperBlend's reflectance white: a Blender diffuse BSDF of
// roughness 1 (Oren-Nayar), which renders at about 0.78 of an ideal Lambertian
// under its sun and cameras.  POV-Ray 3.7 has no Oren-Nayar finish, so it stands
// here as a Lambertian disc of albedo RoughWhiteFactor: the same reading at
// normal incidence, not the same angular shape.
#ifndef (RoughWhiteFactor) #declare RoughWhiteFactor = 0.78; #end  // reading / ideal Lambertian's
#ifndef (LeafWidth)        #declare LeafWidth = 1000; #end         // scene units
#declare RoughWhite =
  disc {
    <0, 1, 0>, y, LeafWidth / 2
    pigment { rgb 1 }
    finish { ambient 0 emission 0 diffuse RoughWhiteFactor specular 0 phong 0 brilliance 1 }
  }
