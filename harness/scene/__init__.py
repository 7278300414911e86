"""Writers of the POV-Ray include files (numbers only) for the batch and transport scenes."""
