from desim.decision import Decision
from desim.scenario import Scenario


class FirstValid:
    """the first valid task in candidate order; else charge if allowed, else wait"""

    def __init__(self, scenario: Scenario):
        self.candidates = scenario.tasks.candidates

    def reset(self, seed: int) -> None:
        pass  # no randomness: nothing to seed

    def act(self, decision: Decision) -> int:
        return decision.valid_actions()[0]  # tasks come first, then charge, then wait


def make_policy(scenario: Scenario) -> FirstValid:
    """FirstValid, built by a factory"""
    return FirstValid(scenario)
