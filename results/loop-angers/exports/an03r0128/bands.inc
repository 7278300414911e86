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
  {4.314202960625713}  // 400.0 nm,
  {1.500139702556104}  // 500.0 nm,
  {0.6304411453422543}  // 600.0 nm,
  {0.3453561113069276}  // 700.0 nm,
  {0.05914152316781897}  // 800.0 nm,
  {0.03940681131960509}  // 900.0 nm,
  {0.03742641126569673}  // 1000.0 nm,
  {0.031978483295817414}  // 1100.0 nm,
  {0.045527008807596046}  // 1200.0 nm,
  {0.05158232278557026}  // 1300.0 nm,
  {0.25454742424719445}  // 1400.0 nm,
  {0.3246057840846926}  // 1500.0 nm,
  {0.15851659754272637}  // 1600.0 nm,
  {0.1599326143856105}  // 1700.0 nm,
  {0.19134705387000686}  // 1800.0 nm,
  {1.2977149327854711}  // 1900.0 nm,
  {0.9842532500390507}  // 2000.0 nm,
  {0.5949415652322574}  // 2100.0 nm,
  {0.46804414967555275}  // 2200.0 nm,
  {0.6943885930978255}  // 2300.0 nm,
  {0.9549120289912267}  // 2400.0 nm
};
#declare ScatteringDepth = array[21][1] {  // scattering optical thickness sigma * d, unitless
  {3.9690659818338454}  // 400.0 nm,
  {3.747665914448527}  // 500.0 nm,
  {3.575968291451958}  // 600.0 nm,
  {3.436951699157213}  // 700.0 nm,
  {3.320906030709019}  // 800.0 nm,
  {3.2218031345403704}  // 900.0 nm,
  {3.1356612344913515}  // 1000.0 nm,
  {3.059722223938065}  // 1100.0 nm,
  {2.992002329782425}  // 1200.0 nm,
  {2.931030424054488}  // 1300.0 nm,
  {2.8756875489666798}  // 1400.0 nm,
  {2.8251042433150406}  // 1500.0 nm,
  {2.7785924737144385}  // 1600.0 nm,
  {2.7355991224885625}  // 1700.0 nm,
  {2.6956733670395896}  // 1800.0 nm,
  {2.6584432772638324}  // 1900.0 nm,
  {2.623598688342173}  // 2000.0 nm,
  {2.5908784430126244}  // 2100.0 nm,
  {2.5600607377848568}  // 2200.0 nm,
  {2.530955713917307}  // 2300.0 nm,
  {2.5033996981524207}  // 2400.0 nm
};
