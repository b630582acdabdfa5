"""Exploration states: what a robot has seen of a true floor at points along its way, the training
and evaluation data of the house-scale goal prior.

A robot (fastmap_ros.worlds.robot) starts on a random cell of a floor's main navigable component
and explores with no goal: at each plan it drives towards a frontier (an observed navigable cell
next to unobserved space), the nearest by path ('nearest', as frontier exploration does) or one
drawn with weight exp(-path / temperature_m) ('random'). The observed mask is kept at the start and
after every plan, until the budget is spent or nothing is left to explore. States do not depend on a
goal, so every category of the floor is a target in each of them.
"""
from dataclasses import dataclass

import numpy as np

from fastmap_ros.worlds.paths import frontier_cells, geodesic
from fastmap_ros.worlds.robot import Agent, Episode, RES, World

POLICIES = ('nearest', 'random')


@dataclass
class ExploreSettings:
    budget_m: float = 120.0  # path budget of one trajectory
    temperature_m: float = 4.0  # 'random': frontiers this much farther are e^-1 as likely
    min_frontier: int = 3  # frontiers of fewer cells are not driven to
    max_states: int = 40  # states kept per trajectory (evenly spaced along it when there are more)


def pick_frontier(agent: Agent, policy: str, rng: np.random.Generator, s: ExploreSettings):
    """The (row, col) to drive to next, or None when no reachable frontier is left."""
    free = agent.observed & agent.world.navigable
    front = frontier_cells(agent.observed, agent.world.navigable)
    if front.sum() < s.min_frontier:
        return None
    source = np.zeros_like(free)
    source[agent.pos] = True
    dist = geodesic(free, source)
    ys, xs = np.nonzero(front & np.isfinite(dist) & (dist > 0))
    if not len(ys):
        return None
    d = dist[ys, xs] * RES
    if policy == 'nearest':
        i = int(np.argmin(d))
    elif policy == 'random':
        w = np.exp(-(d - d.min()) / s.temperature_m)
        i = int(rng.choice(len(d), p=w / w.sum()))
    else:
        raise ValueError(f'policy must be one of {POLICIES}, not {policy!r}')
    return int(ys[i]), int(xs[i])


def explore(world: World, rng: np.random.Generator, policy: str = 'nearest',
            s: ExploreSettings = ExploreSettings()) -> list:
    """One trajectory from a random start -> [observed bool (H, W)], the start first."""
    ys, xs = np.nonzero(world.main)
    if not len(ys):
        return []
    k = int(rng.integers(len(ys)))
    agent = Agent(world, Episode(0, None, (int(ys[k]), int(xs[k]))), budget_m=s.budget_m)
    out = [agent.observed.copy()]
    while not agent.done:
        target = pick_frontier(agent, policy, rng, s)
        if target is None:
            break
        moved = agent.move_to(target)
        agent.plans += 1
        if moved > 0:
            out.append(agent.observed.copy())
        elif agent.pos != target:  # blocked where it stands: the bump was recorded, plan again
            if agent.plans > 4 * s.budget_m:
                break
    if len(out) > s.max_states:
        keep = np.unique(np.linspace(0, len(out) - 1, s.max_states).round().astype(int))
        out = [out[i] for i in keep]
    return out


def coverage(observed: np.ndarray, world: World) -> float:
    """The observed share of the floor's navigable cells."""
    nav = world.navigable
    return float(observed[nav].mean()) if nav.any() else 0.0
