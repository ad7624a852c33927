"""Integer codes of the discretisation choices, as the compiled kernels take them.

Numba reads these module globals as compile-time constants. The names of the
choices, and the map from name to code, are :mod:`adjointdoc.choices`.
"""

#: slope limiters of MUSCL
MINMOD = 0
VANLEER = 1
#: spatial schemes
DONOR = 0
MUSCL = 1
#: time steppers
EULER = 0
SSPRK2 = 1
