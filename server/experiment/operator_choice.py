"""Which simulated operator drives a collection episode: the scripted one or a person of the population.

``ExperimentConfig.operator_model``:

* ``scripted``: ``robot_adapters.simulated_operator.SimulatedOperator``, the demos' scripted
  expert as the operator (the default; the results in ``docs/results`` before v2 used it);
* ``population``: operator model v2 (``robot_adapters.operator_model``). Episode ``i`` of a
  round is driven by person ``i mod POPULATION_SIZE`` of the ``operator_preset`` group
  (population seed 0), so every method and every round meets the same people in the same
  order (a paired design) and the episode records the person as its participant.
"""

from __future__ import annotations

from typing import Any, Final

from server.core.episode_metadata import PARTICIPANT

POPULATION_SIZE: Final = 4  # simulated people per group (the paper's user study had 14)


class OperatorChoice:
    """Builds the operator of each collection episode; the input sequence number carries over
    between people, as one browser connection's would (the server drops older inputs)."""

    def __init__(self, model: str, preset: str, expert: Any, adapter: Any, rate_hz: float) -> None:
        self.model = model
        self.preset = preset
        self.rate_hz = rate_hz
        self._adapter = adapter
        self._current: Any = None
        match model:
            case "scripted":
                from robot_adapters.simulated_operator import SimulatedOperator, profile_from_name

                self._current = SimulatedOperator(expert, profile_from_name(preset), rate_hz)
            case "population":
                from robot_adapters.operator_model import group_spec

                group_spec(preset)  # an unknown group fails before any episode runs
            case _:
                raise ValueError(f"unknown operator model {model!r}; valid: population, scripted")

    def for_episode(self, index: int, seed: int) -> Any:
        """The operator of episode ``index`` of a round (``seed``: the episode's seed)."""
        if self.model == "scripted":
            return self._current
        from robot_adapters.operator_model import SimulatedPerson, make_intent, sample_person

        person = sample_person(self.preset, index % POPULATION_SIZE, seed=0)
        operator = SimulatedPerson(
            make_intent(self._adapter, person.intent, self.rate_hz), person, self.rate_hz, seed
        )
        if self._current is not None:
            operator.seq = self._current.seq
        self._current = operator
        return operator

    def metadata(self, operator: Any) -> dict[str, Any]:
        """Episode metadata naming the person (the population's participant id)."""
        person = getattr(operator, "person", None)
        return {} if person is None else {PARTICIPANT: person.participant_id}
