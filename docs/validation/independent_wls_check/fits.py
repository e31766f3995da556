import numpy as np
from scipy.optimize import least_squares
from model import model, model_jac, NPIX

LB = np.array([-np.inf, -np.inf, 1.0, 0.0, 0.25])
UB = np.array([np.inf, np.inf, np.inf, np.inf, 5.5])
TOL = dict(xtol=1e-10, ftol=1e-10, gtol=1e-10)

def start(d, s_true):
    img = d.reshape(NPIX, NPIX)
    border = np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])
    b0 = max(np.median(border), 0.0)
    N0 = max((d - b0).sum(), 1.0)
    return np.array([5.5, 5.5, N0, b0, s_true])   # candidate pixel centre = ROI centre

def _clip(p):
    return np.clip(p, LB + 1e-12*(LB > -np.inf), UB)

def fit_wls(d, p0, eps2=None, method='trf'):
    """WLS with fixed weights 1/eps2 (default: data weights, paper eq. 9 with RN=0)."""
    if eps2 is None:
        eps2 = np.maximum(d, 0) + 1.0
    w = 1.0 / np.sqrt(eps2)
    fun = lambda p: (model(p) - d) * w
    jac = lambda p: model_jac(p)[1] * w[:, None]
    if method == 'trf':
        r = least_squares(fun, _clip(p0), jac=jac, bounds=(LB, UB), method='trf', x_scale='jac', **TOL)
        return r.x, r.success
    # 'lm' (MINPACK, unconstrained) with the paper's b = q^2 parameterisation; N and s unconstrained
    q0 = p0.copy(); q0[3] = np.sqrt(max(p0[3], 1e-6))
    def f2(q):
        p = q.copy(); p[3] = q[3]**2; return fun(p)
    def j2(q):
        p = q.copy(); p[3] = q[3]**2; J = jac(p); J[:, 3] *= 2*q[3]; return J
    r = least_squares(f2, q0, jac=j2, method='lm', x_scale='jac', **TOL)
    p = r.x.copy(); p[3] = p[3]**2
    return p, r.success

def fit_mle(d, p0):
    """Poisson MLE via least squares on signed deviance residuals: sum r^2 = 2*sum(mu - d log mu) + const."""
    dlogd = np.where(d > 0, d * np.log(np.where(d > 0, d, 1.0)), 0.0)
    def dev(mu):
        D = 2.0 * (mu - d - d * np.log(mu) + dlogd)
        return np.maximum(D, 0.0)
    def fun(p):
        mu = model(p)
        return np.sign(d - mu) * np.sqrt(dev(mu))
    def jac(p):
        mu, J = model_jac(p)
        D = dev(mu)
        sqD = np.sqrt(D)
        a = np.abs(mu - d)
        small = sqD < 1e-6 * np.sqrt(mu)
        fac = np.where(small, 1.0 / np.sqrt(mu), a / (mu * np.where(small, 1.0, sqD)))
        return -fac[:, None] * J
    r = least_squares(fun, _clip(p0), jac=jac, bounds=(LB, UB), method='trf', x_scale='jac', **TOL)
    return r.x, r.success

def fit_irls(d, p_init, plus1=True, maxit=30, tol=1e-7):
    """Iteratively reweighted LS: eps2 = mu(current) + 1 (plus1) or mu (-> Poisson MLE fixed point)."""
    p = p_init.copy()
    for it in range(maxit):
        mu = np.maximum(model(p), 1e-9)
        eps2 = mu + (1.0 if plus1 else 0.0)
        pn, ok = fit_wls(d, p, eps2=eps2)
        if np.max(np.abs(pn[:2] - p[:2])) < tol and abs(pn[2]-p[2]) < 1e-6*pn[2]:
            return pn, ok, it+1
        p = pn
    return p, False, maxit
