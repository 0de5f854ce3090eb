"""The method's finite-state machine: which behaviour drives the robot.

E-stop          engaged (bus e-stop or the robot's own button): stand still, nothing else runs
Approach Goal   a goal is set and the localizer has converged; subsumes Wander
Wander          the default: explore (or random-walk); reactive, sonar-only, while not localized
Idle            wandering switched off and no goal (or inputs gone stale)
Avoid Obstacles always active on top of the others; reported as the mode while it overrides them
"""

from __future__ import annotations

from schemas.messages import NavMode


def select_behaviour(
    estopped: bool, has_goal: bool, localized: bool, wander_enabled: bool, inputs_fresh: bool
) -> NavMode:
    """The behaviour that drives the robot this step (before Avoid Obstacles filters its command)."""
    if estopped:
        return NavMode.ESTOP
    if not inputs_fresh:
        return NavMode.IDLE
    if has_goal and localized:
        return NavMode.APPROACH
    return NavMode.WANDER if wander_enabled else NavMode.IDLE


def reported_mode(behaviour: NavMode, avoiding: bool) -> NavMode:
    """The mode published in NavigatorState: Avoid while avoidance overrides a moving behaviour."""
    if avoiding and behaviour in (NavMode.WANDER, NavMode.APPROACH):
        return NavMode.AVOID
    return behaviour
