"""Independent cross-check of data-weighted WLS (Lin et al. 2017, eq. 9-10) vs CRLB, pure Poisson.
Usage: python check.py NFIT NIRLS SIGMA [out.json]"""
import sys, json, time
import numpy as np
from model import model, crlb
from fits import start, fit_wls, fit_mle, fit_irls

NFIT = int(sys.argv[1]) if len(sys.argv) > 1 else 2500
NIRLS = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
S = float(sys.argv[3]) if len(sys.argv) > 3 else 1.3
OUT = sys.argv[4] if len(sys.argv) > 4 else f'results_s{S}.json'
PHOT = [500, 1000, 2000, 5000]
BG = [0, 1, 5, 20]

def summ(err, crlb_mean):
    n = len(err); sd = err.std(ddof=1); r = sd / np.sqrt(crlb_mean)
    mad = 1.4826 * np.median(np.abs(err - np.median(err)))
    return dict(n=n, ratio=r, se=r / np.sqrt(2 * (n - 1)), ratio_mad=mad / np.sqrt(crlb_mean), bias_x=err.mean())

results = []
T0 = time.time()
for b in BG:
    for N in PHOT:
        rng = np.random.default_rng(1000 * b + N + int(100 * S))
        E = {k: [] for k in ('wls', 'mle', 'irls')}
        Nf = {k: [] for k in ('wls', 'mle', 'irls')}
        cr = []; nfail = {k: 0 for k in E}; sbound = 0
        for i in range(NFIT):
            p = np.array([5.5 + rng.uniform(-.5, .5), 5.5 + rng.uniform(-.5, .5), N, b, S])
            d = rng.poisson(model(p)).astype(float)
            cr.append(crlb(p)[0])
            p0 = start(d, S)
            pw, ok = fit_wls(d, p0); nfail['wls'] += (not ok)
            pm, ok = fit_mle(d, p0); nfail['mle'] += (not ok)
            E['wls'].append(pw[0] - p[0]); Nf['wls'].append(pw[2])
            E['mle'].append(pm[0] - p[0]); Nf['mle'].append(pm[2])
            sbound += (pw[4] <= 0.2501 or pw[4] >= 5.4999)
            if i < NIRLS:
                pi, ok, _ = fit_irls(d, pw); nfail['irls'] += (not ok)
                E['irls'].append(pi[0] - p[0]); Nf['irls'].append(pi[2])
        cr = np.array(cr)
        cr_c = crlb(np.array([5.5, 5.5, N, b, S]))[0]
        row = dict(b=b, N=N, s=S, crlb_mean=cr.mean(), crlb_centre=cr_c, wls_s_at_bound=int(sbound), fails=nfail)
        for k in E:
            e = np.array(E[k]); crm = cr[:len(e)].mean()
            row[k] = summ(e, crm)
            row[k]['N_bias_rel'] = float(np.mean(Nf[k]) / N - 1)
        results.append(row)
        print(f"b={b:3d} N={N:5d} sqrtCRLB={np.sqrt(cr.mean()):.4f} "
              f"WLS {row['wls']['ratio']:.3f}±{row['wls']['se']:.3f} (Nb {100*row['wls']['N_bias_rel']:+.2f}%) "
              f"MLE {row['mle']['ratio']:.3f}±{row['mle']['se']:.3f} (Nb {100*row['mle']['N_bias_rel']:+.2f}%) "
              f"IRLS {row['irls']['ratio']:.3f}±{row['irls']['se']:.3f} (Nb {100*row['irls']['N_bias_rel']:+.2f}%) "
              f"fails {nfail} sbound {sbound}  t={time.time()-T0:.0f}s", flush=True)
        json.dump(results, open(OUT, 'w'), indent=1, default=float)
