"""SI conversion factors: the one place where the seed's cm, ms and cm^2/s become SI.

Multiply a number given in the named unit by the factor to get SI, e.g. ``1.1 * CM2_PER_S`` is the
seed's D_par in m^2/s and ``2.5 * MS`` its tau_U in seconds.
"""

CM = 1e-2          #: centimetre in metres
MM = 1e-3          #: millimetre in metres
UM = 1e-6          #: micrometre in metres
MS = 1e-3          #: millisecond in seconds
US = 1e-6          #: microsecond in seconds
CM2_PER_S = 1e-4   #: cm^2/s in m^2/s
CM_PER_S = 1e-2    #: cm/s in m/s
MPA = 1e6          #: megapascal in pascals
KPA = 1e3          #: kilopascal in pascals
