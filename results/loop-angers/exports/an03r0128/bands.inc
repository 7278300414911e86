// bands.inc -- leaf an03r0128: the optical thicknesses of every wavelength band,
// written by harness.scene.export from validated numbers.  Band k (1-based) is
// animation frame k of leaf.ini; array index k - 1.  Layer 0 is the upper (lit)
// layer, layer 1 the lower one (two-layer leaves only).
#declare BandCount = 21;  // wavelength bands (frames)
#declare LayerCount = 1;  // slabs stacked in the leaf
#declare Asymmetry = 0.5;  // Henyey-Greenstein mean scattering cosine g, unitless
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
  {4.31420368155831}  // 400.0 nm,
  {1.5001398637242138}  // 500.0 nm,
  {0.6304413083155095}  // 600.0 nm,
  {0.34535619198910533}  // 700.0 nm,
  {0.059141514726584604}  // 800.0 nm,
  {0.03940681165944422}  // 900.0 nm,
  {0.03742641362248693}  // 1000.0 nm,
  {0.03197848731242648}  // 1100.0 nm,
  {0.04552701051496181}  // 1200.0 nm,
  {0.05158232519374441}  // 1300.0 nm,
  {0.2545473935968246}  // 1400.0 nm,
  {0.3246057535660163}  // 1500.0 nm,
  {0.1585165932334645}  // 1600.0 nm,
  {0.15993261596391667}  // 1700.0 nm,
  {0.19134704724559853}  // 1800.0 nm,
  {1.297714737091007}  // 1900.0 nm,
  {0.9842531196385527}  // 2000.0 nm,
  {0.59494154289984}  // 2100.0 nm,
  {0.4680441461317067}  // 2200.0 nm,
  {0.6943885993809751}  // 2300.0 nm,
  {0.9549119807856167}  // 2400.0 nm
};
#declare ScatteringDepth = array[21][1] {  // scattering optical thickness sigma * d, unitless
  {3.9690649779432183}  // 400.0 nm,
  {3.7476651521678312}  // 500.0 nm,
  {3.575967708802421}  // 600.0 nm,
  {3.4369512567505316}  // 700.0 nm,
  {3.3209057016635133}  // 800.0 nm,
  {3.2218028995393726}  // 900.0 nm,
  {3.135661079101098}  // 1000.0 nm,
  {3.059722137037372}  // 1100.0 nm,
  {2.9920023025877662}  // 1200.0 nm,
  {2.931030449485724}  // 1300.0 nm,
  {2.875687621218305}  // 1400.0 nm,
  {2.825104357556954}  // 1500.0 nm,
  {2.7785926258773896}  // 1600.0 nm,
  {2.7355993091067035}  // 1700.0 nm,
  {2.6956735851325755}  // 1800.0 nm,
  {2.658443524246971}  // 1900.0 nm,
  {2.623598961956872}  // 2000.0 nm,
  {2.590878741271799}  // 2100.0 nm,
  {2.5600610589295423}  // 2200.0 nm,
  {2.5309560563817897}  // 2300.0 nm,
  {2.503400060535925}  // 2400.0 nm
};
