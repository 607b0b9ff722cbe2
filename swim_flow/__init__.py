"""swim-flow: a generic dataflow runtime (YAML graphs of node processes over Zenoh, recorded to Rerun).

Node authors need ``NodeSpec``, ``Port``, ``param``, ``Node``/``Event``/``EventType`` and the
message types from ``swim_flow.messages``. Imports stay light: no Zenoh or Rerun at import time.
"""

from .messages import Array, Header, Image, Points2D, Record, Text
from .node import Event, EventType, Node
from .spec import NodeSpec, Port, param

__all__ = ["Array", "Event", "EventType", "Header", "Image", "Node", "NodeSpec", "Points2D", "Port",
           "Record", "Text", "param"]
