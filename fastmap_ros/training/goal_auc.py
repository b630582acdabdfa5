"""How well a goal likelihood points at the goal from a robot's map: the AUC with which it ranks
the unseen cells near the true goal (within NEAR_GOAL_M) among all unseen navigable and goal cells
(0.5: no better than chance). scripts/likelihood_auc.py and the goal prior's validation use it."""
import numpy as np
from scipy import ndimage
from scipy.stats import rankdata

NEAR_GOAL_M = 0.5


def auc(positive: np.ndarray, score: np.ndarray) -> float:
    """Area under the ROC curve of score for the positive cells (ties count half)."""
    ranks = rankdata(score)
    n1 = int(positive.sum())
    n0 = len(positive) - n1
    return float((ranks[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def near_goal_auc(goal: np.ndarray, observed: np.ndarray, navigable: np.ndarray, score: np.ndarray,
                  resolution: float = 0.05):
    """AUC of score (H, W) for the unseen cells within NEAR_GOAL_M of a goal cell among the unseen
    navigable and goal cells; None when all or none of them are near the goal."""
    unseen = ~observed & (navigable | goal)
    near = (ndimage.distance_transform_edt(~goal) * resolution <= NEAR_GOAL_M)[unseen]
    if near.all() or not near.any():
        return None
    return auc(near, np.asarray(score, np.float64)[unseen])
