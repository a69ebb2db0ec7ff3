"""The bi-level loop (Alg. 2), its configuration, run directories and the ``morse train`` command."""
