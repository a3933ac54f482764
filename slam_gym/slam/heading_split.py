"""Association under a heading too uncertain for one linearisation: the prior split into a
Gaussian sum along the heading (Alspach & Sorenson, "Nonlinear Bayesian estimation using Gaussian
sum approximations", IEEE TAC 17(4), 1972), scored as multiple pairing hypotheses are.

After a long blind stretch (a wall pushed through a narrow camera) the heading SD can reach
0.5-1 rad. A range-bearing sighting then has a curved posterior (the robot anywhere on an arc
around the feature, its heading tied to where), and an EKF update linearised at the prior mean
moves the position the wrong way and collapses the covariance, while the gates, wide in bearing,
let a look-alike pair. Here the prior is split into components along the heading: component k
is the prior conditioned on a heading pseudo-reading ``theta_k`` with variance ``r``, chosen so that
each component's heading SD is ``component_sd`` (linearisation holds there):

    K = P e / (P_tt + r),   x_k = x + K (theta_k - theta),   P_c = P - K e^T P   (the same for all k),
    weight w_k ~ N(theta_k; theta, P_tt + r).

The scan is associated at every component; a component's likelihood is its pairings' joint
Gaussian density times the clutter density ``rho`` for each unpaired observation, times, for
each mapped feature the component's pose expects in view, the detection probability ``p_D`` if
paired and ``1 - p_D`` if not (the negative information of a track score, Reid, "An algorithm
for tracking multiple targets", IEEE TAC 24(6), 1979): a heading at which two observations fit
two look-alike features but the features that heading puts in view are all missed is no
likelier than the others. A component is the prior moved by ``K (theta_k - theta)`` the way an
update's correction moves it (``FeatureEKF.moved``): with the invariant filter the robot and
the features placed since the heading became uncertain turn together on their arcs, so that
those features, which say nothing of the heading, fit every component alike (added linearly,
they would fit only the components near the mean and narrow the heading on no evidence).

When the most likely pairing hypothesis pairs at least ``MIN_PAIRED`` observations and holds at
least ``dominance`` of the posterior weight, the prior is collapsed to that hypothesis' posterior
over the Gaussian sum: every component weighed by its prior weight times the hypothesis'
density there (its pairings' Gaussian density and its detection term), moment-matched (a rank-1
widening of ``P_c`` along ``K``). Every component counts, not only those whose own association
chose the hypothesis: the gates' hard choice leaves a hypothesis chosen at one or two
components, and matched over those alone the collapse would be as certain as one component
(``component_sd``) wherever the scan fits a range of headings. The ordinary association and
update then run on the collapsed prior, so the scan's heading evidence counts in the weights and
once more in the update. What becomes of a scan no hypothesis dominates is the caller's choice
(``FeatureSLAM`` holds it back if the most likely hypothesis pairs anything, and pairs none of
it if that hypothesis pairs nothing).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from .ekf import FeatureEKF

# Components reach this many prior SD either side of the mean (at most half a turn).
SPAN_SD = 3.0
# The detection probability a component's expected features are scored with is at most this:
# the filter knows no walls, so a feature in view may be hidden, and a miss costs at most log 5.
MAX_DETECTION = 0.8
# A hypothesis collapses the prior only if it pairs at least this many observations: one sighting
# leaves the heading tied to the position along an arc, and one clutter detection falls into some
# component's gate.
MIN_PAIRED = 2


def heading_components(ekf: FeatureEKF, component_sd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(offsets d_k (K,) of the component means along ``gain``, log prior weights (K,), gain (N,),
    component covariance P_c (N, N)) of the heading split (module docstring)."""
    P = ekf.P
    ptt = float(P[2, 2])
    c2 = component_sd * component_sd
    if not ptt > c2:
        raise ValueError(f"heading split: the heading variance {ptt!r} must exceed the components' {c2!r}")
    r = c2 * ptt / (ptt - c2)  # the pseudo-reading's variance leaving c2 in each component
    sd = math.sqrt(ptt)
    half = min(SPAN_SD * sd, math.pi)
    n = int(math.ceil(half / (2.0 * component_sd)))
    offsets = np.linspace(-half, half, 2 * n + 1)  # spacing at most 2 component SD
    log_w = -0.5 * offsets * offsets / (ptt + r)
    gain = P[:, 2] / (ptt + r)
    Pc = P - np.outer(gain, P[2])
    return offsets, log_w, gain, 0.5 * (Pc + Pc.T)


class HeadingSplit(NamedTuple):
    """The outcome of ``split_heading``: the most likely pairing hypothesis (m,) and, when it
    dominates, the prior collapsed to it (x (N,), P (N, N); else None)."""

    assoc: np.ndarray
    x: np.ndarray | None
    P: np.ndarray | None

    @property
    def dominant(self) -> bool:
        return self.x is not None


def split_heading(ekf: FeatureEKF, component_sd: float, dominance: float, log_clutter_density: float,
                  associate: Callable[[FeatureEKF], np.ndarray],
                  log_likelihood: Callable[[FeatureEKF, np.ndarray], float],
                  log_detection: Callable[[FeatureEKF, np.ndarray], float] | None = None) -> HeadingSplit:
    """The heading split of ``ekf``'s prior scored on a scan (module docstring): the most likely
    hypothesis, dominant when it pairs at least ``MIN_PAIRED`` observations and holds at least
    ``dominance`` of the posterior weight, and then the prior collapsed to its posterior over all
    the components.

    ``associate(component)``: the scan's pairing (m,) (-1 unpaired) at a component (a
    ``FeatureEKF`` with the component's state); ``log_likelihood(component, assoc)``: the log
    Gaussian density of its pairings (asked only of a pairing with some, and of the dominant
    hypothesis at every component: a value that is not finite leaves that component out of the
    collapse, and none finite leaves the split not dominant). Each unpaired observation adds
    ``log_clutter_density`` (per unit of the observation space). ``log_detection(component,
    assoc)``, if given, adds the log probability of which expected features the pairing found
    and missed. ``ekf`` is not changed."""
    offsets, log_w, gain, Pc = heading_components(ekf, component_sd)
    hypotheses, scores = [], np.empty(len(offsets))
    for k, d in enumerate(offsets):
        comp = ekf.moved(gain * d, Pc)
        assoc = associate(comp)
        paired = assoc >= 0
        scores[k] = log_w[k] + (log_likelihood(comp, assoc) if paired.any() else 0.0) \
            + int((~paired).sum()) * log_clutter_density
        if log_detection is not None:
            scores[k] += log_detection(comp, assoc)
        hypotheses.append(tuple(assoc.tolist()))
    post = np.exp(scores - scores.max())
    post /= post.sum()
    best = hypotheses[int(np.argmax(scores))]
    assoc = np.array(best, dtype=np.intp).reshape(-1)
    mine = np.array([h == best for h in hypotheses])
    if int((assoc >= 0).sum()) < MIN_PAIRED or post[mine].sum() < dominance:
        return HeadingSplit(assoc, None, None)
    # The hypothesis' posterior over all the components, whether or not a component's own
    # association chose it (module docstring); its clutter term, the same at each, cancels.
    # The components are built again rather than kept: with the invariant filter each holds a
    # copy of P.
    fit = np.empty(len(offsets))
    for k, d in enumerate(offsets):
        comp = ekf.moved(gain * d, Pc)
        fit[k] = log_w[k] + log_likelihood(comp, assoc)
        if log_detection is not None:
            fit[k] += log_detection(comp, assoc)
    fit[~np.isfinite(fit)] = -np.inf  # a density that could not be formed there
    if not np.isfinite(fit).any():
        return HeadingSplit(assoc, None, None)
    w = np.exp(fit - fit.max())
    w /= w.sum()
    mean_d = float(w @ offsets)
    var_d = float(w @ (offsets - mean_d) ** 2)
    collapsed = ekf.moved(gain * mean_d, Pc + var_d * np.outer(gain, gain))
    return HeadingSplit(assoc, collapsed.x, collapsed.P)
