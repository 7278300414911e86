// white_transmitter.inc -- the transmittance white reference: an ideal diffuse
// (Lambertian) transmitter of transmittance 1, a disc in the plane y = 0 (the
// leaf's dark face), lit from above and seen from below.  POV-Ray 3.7's second
// `diffuse` value is the back-side diffuse: light arriving on the far side of
// the surface from the viewer, returned as irradiance * cos like `diffuse 1`.
#ifndef (LeafWidth) #declare LeafWidth = 0.8; #end  // scene units

#declare WhiteTransmitter =
  disc {
    <0, 0, 0>, y, LeafWidth / 2
    pigment { rgb 1 }
    finish { ambient 0 emission 0 diffuse 0, 1 specular 0 phong 0 brilliance 1 }
  }
