// profile_camera.inc -- the camera of one side of the leaf.
// HyperBlend: perspective cameras with a 50 mm lens on Blender's 36 mm sensor
// (horizontal field of view 2 atan(18 / 50) = 39.6 degrees), on the leaf normal,
// CameraDistance from the leaf centre.  Perspective = 0 gives the clean
// physical detector instead: parallel rays along the normal (an orthographic
// camera whose view is far smaller than the leaf).
#ifndef (Perspective)    #declare Perspective = 1; #end
#ifndef (CameraAngle)    #declare CameraAngle = 39.6; #end     // degrees, horizontal field of view
#ifndef (CameraDistance) #declare CameraDistance = 1250; #end  // scene units from the leaf centre (y = 0.5)

#macro ProfileCamera(Side)  // Side 1: above, looking down (R); -1: below, looking up (T)
  camera {
    #if (Perspective)
      perspective
      location <0, 0.5 + Side * CameraDistance, 0>
      angle CameraAngle
    #else
      orthographic
      location <0, 0.5 + Side * CameraDistance, 0>
      right x * 1 up z * 1  // a 1 x 1 window: every ray along the normal
    #end
    sky z
    look_at <0, 0.5, 0>
  }
#end
