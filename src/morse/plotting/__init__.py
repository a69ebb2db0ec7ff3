"""Figures (optional extra ``plot``): matplotlib is imported lazily, inside the functions that draw
(:func:`morse.plotting.figure.pyplot`); every figure is saved atomically (:func:`.figure.save_figure`)."""
