"""The closed loop on measured leaves: effect library, fits and selection, noise, verdict, runner, generalisation."""
