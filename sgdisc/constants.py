"""Physical and astronomical constants in cgs, as plain floats.

Sources: CODATA 2022 (exact SI-defined values where applicable) and IAU 2015
Resolution B3 nominal solar values, as tabulated in ``astropy.constants``
(astropy 8.0). Each value is written out so that no Quantity enters jitted code;
``tests/test_constants.py`` checks every value against astropy.
"""

# --- fundamental (CODATA 2022) ---
G = 6.67430e-8  # gravitational constant [cm^3 g^-1 s^-2]
C_LIGHT = 2.99792458e10  # speed of light [cm s^-1], exact
H_PLANCK = 6.62607015e-27  # Planck constant [erg s], exact
K_B = 1.380649e-16  # Boltzmann constant [erg K^-1], exact
SIGMA_SB = 5.670374419e-5  # Stefan-Boltzmann constant [erg cm^-2 s^-1 K^-4] = 2 pi^5 k^4 / (15 h^3 c^2)
A_RAD = 4.0 * SIGMA_SB / C_LIGHT  # radiation constant [erg cm^-3 K^-4]
M_P = 1.67262192595e-24  # proton mass [g]
M_U = 1.66053906892e-24  # atomic mass unit [g]; mean molecular weights are in units of M_U
M_H = 1.00784 * M_U  # hydrogen atom mass [g] (standard atomic weight 1.00784)

# --- astronomical (IAU 2012 / 2015) ---
AU = 1.495978707e13  # astronomical unit [cm], exact (IAU 2012 B2)
PC = AU * 648000.0 / 3.141592653589793  # parsec [cm] = au / tan(1 arcsec) (IAU 2015 B2)
M_SUN = 1.988409870698051e33  # solar mass [g] = (GM)_sun^N / G (IAU 2015 B3 with CODATA G)
R_SUN = 6.957e10  # nominal solar radius [cm] (IAU 2015 B3)
L_SUN = 3.828e33  # nominal solar luminosity [erg s^-1] (IAU 2015 B3)
YEAR = 365.25 * 86400.0  # Julian year [s]
MSUN_PER_YR = M_SUN / YEAR  # 1 M_sun/yr in [g s^-1]

# --- radio ---
JY = 1.0e-23  # jansky [erg s^-1 cm^-2 Hz^-1]
ARCSEC = 3.141592653589793 / 648000.0  # arcsecond [rad]

# --- gas ---
# Molecular H2 + He mixture with hydrogen and helium mass fractions X = 0.70, Y = 0.28
# (metals Z = 0.02 contribute no particles): mu = 1 / (X/2 + Y/4) = 2.381, the value used by
# Forgan & Rice (2011) and Hall et al. (2016).
MU_MOLECULAR = 2.38
X_HYDROGEN = 0.70  # hydrogen mass fraction
Y_HELIUM = 0.28  # helium mass fraction
