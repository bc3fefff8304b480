"""The lane graph of a ``LaneMap``: lane ids checked and successor / predecessor references resolved."""

from __future__ import annotations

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
