// sky.inc -- the light of HyperBlend's scene: a sun of finite angular size and
// Blender's default world, a uniform grey radiance from every direction (below
// the leaf too).  Parallel lights only: POV-Ray media are lit by light sources,
// never by a background or by radiosity, so the world is a dome of WorldLights
// parallel lights spread evenly over the sphere (a Fibonacci lattice), each
// carrying WorldRadiance * 4 pi / WorldLights of irradiance, and the sun is
// SunLights parallel lights on a Vogel spiral over its disc, SunIrradiance / SunLights each.
// Light sources are never seen by camera rays, so neither is counted directly.
#ifndef (SunIrradiance) #declare SunIrradiance = 1.0; #end    // arbitrary units (Blender: sun strength 1)
#ifndef (SunAngle)      #declare SunAngle = 11.4; #end        // degrees, angular diameter (0: a point)
#ifndef (SunLights)     #declare SunLights = 19; #end
#ifndef (WorldRadiance) #declare WorldRadiance = 0.050876; #end  // per unit SunIrradiance and sr (Blender's grey)
#ifndef (WorldLights)   #declare WorldLights = 48; #end
#ifndef (LightDistance) #declare LightDistance = 1e5; #end    // scene units: only the direction matters

#macro ParallelLight(Direction, Irradiance)  // Direction: unit vector towards the light
  light_source { LightDistance * Direction color rgb Irradiance parallel point_at <0, 0.5, 0> }
#end

#declare GoldenAngle = pi * (3 - sqrt(5));
#if (SunAngle > 0)
  #declare K = 0;
  #while (K < SunLights)
    #declare Off = radians(SunAngle / 2) * sqrt((K + 0.5) / SunLights);  // equal areas of the disc
    #declare Az = K * GoldenAngle;
    ParallelLight(<sin(Off) * cos(Az), cos(Off), sin(Off) * sin(Az)>, SunIrradiance / SunLights)
    #declare K = K + 1;
  #end
#else
  ParallelLight(y, SunIrradiance)
#end
#if (WorldRadiance > 0)
  #declare K = 0;
  #while (K < WorldLights)
    #declare CosZ = 1 - 2 * (K + 0.5) / WorldLights;  // equal solid angles over the sphere
    #declare Az = K * GoldenAngle;
    ParallelLight(<sqrt(1 - CosZ * CosZ) * cos(Az), CosZ, sqrt(1 - CosZ * CosZ) * sin(Az)>,
                  WorldRadiance * 4 * pi / WorldLights)
    #declare K = K + 1;
  #end
#end
