import numpy as np
from scipy.special import erf
SQ2 = np.sqrt(2.0); SQ2PI = np.sqrt(2*np.pi)
NPIX = 11
edges = np.arange(NPIX + 1, dtype=float)  # pixel c spans [c, c+1)

def _axis(x, s):
    """E(c), dE/dx, dE/ds for one axis."""
    u = edges - x
    e = erf(u / (SQ2 * s))
    phi = np.exp(-u**2 / (2*s*s)) / (SQ2PI * s)
    E = 0.5 * (e[1:] - e[:-1])
    dEx = phi[:-1] - phi[1:]
    uphi = u * phi
    dEs = -(uphi[1:] - uphi[:-1]) / s
    return E, dEx, dEs

def model(p):
    x, y, N, b, s = p
    Ex, _, _ = _axis(x, s); Ey, _, _ = _axis(y, s)
    return (N * np.outer(Ey, Ex) + b).ravel()   # rows = y, cols = x

def model_jac(p):
    x, y, N, b, s = p
    Ex, dEx, dEsx = _axis(x, s); Ey, dEy, dEsy = _axis(y, s)
    mu = (N * np.outer(Ey, Ex) + b).ravel()
    J = np.empty((NPIX*NPIX, 5))
    J[:, 0] = N * np.outer(Ey, dEx).ravel()
    J[:, 1] = N * np.outer(dEy, Ex).ravel()
    J[:, 2] = np.outer(Ey, Ex).ravel()
    J[:, 3] = 1.0
    J[:, 4] = N * (np.outer(Ey, dEsx) + np.outer(dEsy, Ex)).ravel()
    return mu, J

def crlb(p):
    mu, J = model_jac(p)
    I = (J / mu[:, None]).T @ J
    return np.diag(np.linalg.inv(I))
