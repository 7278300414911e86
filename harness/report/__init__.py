"""Everything that writes tables, figures, prose and manifests into a run folder."""
