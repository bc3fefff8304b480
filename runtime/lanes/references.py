"""The lane graph of a ``LaneMap``: lane ids checked and successor / predecessor references resolved."""

from __future__ import annotations

from collections.abc import Sequence

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.proto import pb


def lane_index_of(lane_map: pb.LaneMap) -> dict[str, int]:
    """``{lane id: index in lane_map.lanes}``.

    Raises:
        GraphsimInputError: An empty or duplicate lane id, naming its index.
    """
    index_of: dict[str, int] = {}
    for i, lane in enumerate(lane_map.lanes):
        if not lane.id:
            raise GraphsimInputError(f"lane_map.lanes[{i}] field 'id' is empty")
        if lane.id in index_of:
            raise GraphsimInputError(
                f"lane_map.lanes[{i}] field 'id': duplicate lane id '{lane.id}' (also lanes[{index_of[lane.id]}])"
            )
        index_of[lane.id] = i
    return index_of


def lane_successors(
    lane_map: pb.LaneMap, index_of: dict[str, int], strict: bool
) -> tuple[list[list[int]], list[tuple[str, str, str]]]:
    """Each lane's successor lane indices, from both ``successors`` and ``predecessors`` fields.

    Args:
        lane_map: The map (degenerate lanes already dropped).
        index_of: :func:`lane_index_of` of the map.
        strict: Raise on a reference naming no lane of the map instead of returning it.

    Returns:
        ``succ[i]``: indices of the lanes following lane ``i`` (a predecessor reference of lane
        ``j`` to ``i`` adds ``j`` to ``succ[i]``), and the dangling references as
        ``(lane_id, field, ref)`` in map order.

    Raises:
        GraphsimInputError: (``strict``) a reference naming no lane of the map.
    """
    succ: list[list[int]] = [[] for _ in lane_map.lanes]
    dangling = []
    for i, lane in enumerate(lane_map.lanes):
        for field_name, refs in (("successors", lane.successors), ("predecessors", lane.predecessors)):
            for ref in refs:
                j = index_of.get(ref)
                if j is None:
                    if strict:
                        raise GraphsimInputError(f"lane '{lane.id}' field '{field_name}': no lane with id '{ref}'")
                    dangling.append((lane.id, field_name, ref))
                elif field_name == "successors":
                    succ[i].append(j)
                else:
                    succ[j].append(i)
    return succ, dangling


def dangling_message(dangling: Sequence[tuple[str, str, str]]) -> str:
    """The warning for the dropped references of :func:`lane_successors` (non-empty), with the first."""
    lane, field_name, ref = dangling[0]
    return (
        f"lane map: dropped {len(dangling)} successor/predecessor reference(s) to lanes not in the map, "
        f"e.g. lane '{lane}' field '{field_name}' -> '{ref}'"
    )


def linked_lanes(
    lane_ids: Sequence[str], successors: Sequence[Sequence[int]]
) -> tuple[tuple[tuple[int, ...], ...], tuple[tuple[int, ...], ...]]:
    """Each lane's successor and predecessor lane indices (sorted, without repeats) from its successors.

    Raises:
        GraphsimInputError: A successor index naming no lane, naming the lane.
    """
    n = len(lane_ids)
    succ: list[set[int]] = [set() for _ in range(n)]
    pred: list[set[int]] = [set() for _ in range(n)]
    for i, links in enumerate(successors):
        for j in links:
            if not 0 <= j < n:
                raise GraphsimInputError(f"lane '{lane_ids[i]}' (lanes[{i}]) field 'successors': no lane index {j}")
            succ[i].add(int(j))
            pred[int(j)].add(i)
    return tuple(tuple(sorted(s)) for s in succ), tuple(tuple(sorted(p)) for p in pred)
