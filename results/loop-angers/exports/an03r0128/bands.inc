// bands.inc -- leaf an03r0128: the optical thicknesses of every wavelength band,
// written by harness.scene.export from validated numbers.  Band k (1-based) is
// animation frame k of leaf.ini; array index k - 1.  Layer 0 is the upper (lit)
// layer, layer 1 the lower one (two-layer leaves only).
#declare BandCount = 21;  // wavelength bands (frames)
#declare LayerCount = 1;  // slabs stacked in the leaf
#declare Asymmetry = 0.9147084535340575;  // Henyey-Greenstein mean scattering cosine g, unitless
#declare LayerThickness = 1.0;  // model length unit; drawn at unit thickness
#declare BandWavelength = array[21] {  // nm
  400.0,
  500.0,
  600.0,
  700.0,
  800.0,
  900.0,
  1000.0,
  1100.0,
  1200.0,
  1300.0,
  1400.0,
  1500.0,
  1600.0,
  1700.0,
  1800.0,
  1900.0,
  2000.0,
  2100.0,
  2200.0,
  2300.0,
  2400.0
};
#declare AbsorptionDepth = array[21][1] {  // absorption optical thickness sigma * d, unitless
  {2.537916615454682}  // 400.0 nm,
  {0.8559341146952216}  // 500.0 nm,
  {0.34755471667668864}  // 600.0 nm,
  {0.18476487600799635}  // 700.0 nm,
  {0.023319066797060382}  // 800.0 nm,
  {0.02019294896747902}  // 900.0 nm,
  {0.02180224403062781}  // 1000.0 nm,
  {0.019645239222004483}  // 1100.0 nm,
  {0.028088641974113617}  // 1200.0 nm,
  {0.03181037430603886}  // 1300.0 nm,
  {0.15825164975700692}  // 1400.0 nm,
  {0.20155009120642567}  // 1500.0 nm,
  {0.09810668267712845}  // 1600.0 nm,
  {0.09880550015317899}  // 1700.0 nm,
  {0.11846823213042842}  // 1800.0 nm,
  {0.8079685206642402}  // 1900.0 nm,
  {0.6122644938100333}  // 2000.0 nm,
  {0.3683967183700528}  // 2100.0 nm,
  {0.28939971404226517}  // 2200.0 nm,
  {0.42900656282338423}  // 2300.0 nm,
  {0.591666187142813}  // 2400.0 nm
};
#declare ScatteringDepth = array[21][1] {  // scattering optical thickness sigma * d, unitless
  {15.706944378966607}  // 400.0 nm,
  {15.475796065175391}  // 500.0 nm,
  {15.289461540466803}  // 600.0 nm,
  {15.133669373382611}  // 700.0 nm,
  {14.999999785336433}  // 800.0 nm,
  {14.883075190006725}  // 900.0 nm,
  {14.779255089640424}  // 1000.0 nm,
  {14.685962413129076}  // 1100.0 nm,
  {14.601307185631008}  // 1200.0 nm,
  {14.523862917049295}  // 1300.0 nm,
  {14.452526976289379}  // 1400.0 nm,
  {14.38642977512551}  // 1500.0 nm,
  {14.324873643876508}  // 1600.0 nm,
  {14.267290476808428}  // 1700.0 nm,
  {14.213211638681225}  // 1800.0 nm,
  {14.162246111214325}  // 1900.0 nm,
  {14.114064315966214}  // 2000.0 nm,
  {14.06838593395933}  // 2100.0 nm,
  {14.024970594496262}  // 2200.0 nm,
  {13.98361065974087}  // 2300.0 nm,
  {13.9441255641924}  // 2400.0 nm
};
