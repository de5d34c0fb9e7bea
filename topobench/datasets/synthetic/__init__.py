"""The embedded synthetic world: a procedurally generated, rendered floor plan (DESIGN §4)."""
