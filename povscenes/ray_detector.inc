// ray_detector.inc -- one mesh_camera face that sends a single ray from a given
// point in a given direction.  With mesh_camera distribution 0 the ray starts
// at the face's centroid along its normal, and POV-Ray's face normal is
// (V3 - V1) x (V2 - V1) for vertices V1, V2, V3 (checked against the nadir faces
// of nadir_detector.inc by tests/test_multiple_scattering_render.py).
#ifndef (RayFaceSize) #declare RayFaceSize = 1e-4; #end  // scene units; tiny, so the origin is exact

// Origin: where the ray starts.  Direction: where it goes (any length).
#macro DetectorRay(Origin, Direction)
  #local D = vnormalize(Direction);
  #local Helper = <0, 0, 1>;
  #if (abs(vdot(D, Helper)) > 0.9) #local Helper = <1, 0, 0>; #end
  #local U = vnormalize(vcross(Helper, D));
  #local V = vcross(D, U);   // U x V = D
  triangle { Origin + RayFaceSize * V, Origin + RayFaceSize * U, Origin - RayFaceSize * (U + V) }
#end
