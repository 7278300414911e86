// nadir_detector.inc -- one detector ray per face of a mesh_camera
// (distribution 0: pixel k of the image is the ray of face k).  A face's ray
// starts at its centroid and leaves along its normal, so a face's winding sets
// the direction it looks in.
#ifndef (DetectorFaceSize) #declare DetectorFaceSize = 0.02; #end  // scene units

// A small triangle centred on Centre whose ray looks straight down (Down = true)
// or straight up.  The vertex order was found by rendering (tests/test_detector.py):
// POV-Ray's coordinate system is left-handed.
#macro DetectorFace(Centre, Down)
  #local S = DetectorFaceSize;
  #if (Down)
    triangle { Centre + <-S, 0, -S>, Centre + <0, 0, S>, Centre + <S, 0, -S> }
  #else
    triangle { Centre + <-S, 0, -S>, Centre + <S, 0, -S>, Centre + <0, 0, S> }
  #end
#end
