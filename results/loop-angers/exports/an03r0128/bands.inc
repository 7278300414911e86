// bands.inc -- leaf an03r0128: the optical thicknesses of every wavelength band,
// written by harness.scene.export from validated numbers.  Band k (1-based) is
// animation frame k of leaf.ini; array index k - 1.  Layer 0 is the upper (lit)
// layer, layer 1 the lower one (two-layer leaves only).
#declare BandCount = 21;  // wavelength bands (frames)
#declare LayerCount = 1;  // slabs stacked in the leaf
#declare Asymmetry = 0.9147094547832844;  // Henyey-Greenstein mean scattering cosine g, unitless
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
  {2.5379416569659767}  // 400.0 nm,
  {0.8559411788750434}  // 500.0 nm,
  {0.347551365966231}  // 600.0 nm,
  {0.18476369741366258}  // 700.0 nm,
  {0.023318776203040056}  // 800.0 nm,
  {0.020192701931918564}  // 900.0 nm,
  {0.021801989059997553}  // 1000.0 nm,
  {0.01964500455704888}  // 1100.0 nm,
  {0.028088337105976937}  // 1200.0 nm,
  {0.031810025438045286}  // 1300.0 nm,
  {0.15825023801860336}  // 1400.0 nm,
  {0.20154822850764537}  // 1500.0 nm,
  {0.09810569587999106}  // 1600.0 nm,
  {0.09880446137151706}  // 1700.0 nm,
  {0.1184670513208435}  // 1800.0 nm,
  {0.8079616107151908}  // 1900.0 nm,
  {0.6122591216515281}  // 2000.0 nm,
  {0.36839305960765834}  // 2100.0 nm,
  {0.28939673350221135}  // 2200.0 nm,
  {0.4290020568339584}  // 2300.0 nm,
  {0.5916604046851204}  // 2400.0 nm
};
#declare ScatteringDepth = array[21][1] {  // scattering optical thickness sigma * d, unitless
  {15.706907578211023}  // 400.0 nm,
  {15.475771547880724}  // 500.0 nm,
  {15.289446796685255}  // 600.0 nm,
  {15.133662711982375}  // 700.0 nm,
  {14.999999993227288}  // 800.0 nm,
  {14.883081356699146}  // 900.0 nm,
  {14.779266507904012}  // 1000.0 nm,
  {14.68597851862172}  // 1100.0 nm,
  {14.601327518147224}  // 1200.0 nm,
  {14.523887094534592}  // 1300.0 nm,
  {14.452554676780936}  // 1400.0 nm,
  {14.386460723821722}  // 1500.0 nm,
  {14.324907603642085}  // 1600.0 nm,
  {14.267327241049566}  // 1700.0 nm,
  {14.213251025897709}  // 1800.0 nm,
  {14.162287960764747}  // 1900.0 nm,
  {14.11410848472785}  // 2000.0 nm,
  {14.06843229365935}  // 2100.0 nm,
  {14.025019029554404}  // 2200.0 nm,
  {13.983661065507247}  // 2300.0 nm,
  {13.944177845494366}  // 2400.0 nm
};
