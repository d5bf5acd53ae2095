"""The fleet bus: VDA 5050 2.0 master control and an emulated fleet over MQTT.

An adapter of the plant and its twin (docs/ARCHITECTURE.md, "Layers"), importing nothing of
``agents`` (allocators come by name from :func:`desim.policy.make_policy`):

- :mod:`desim.fleet.messages`: pydantic models of the messages; :mod:`desim.fleet.schema`:
  validation against the official JSON schemas (vendored in ``schemas/``);
- :mod:`desim.fleet.master`: the master control's state logic (a twin of the fleet fed by state
  messages, dispatching orders), with :mod:`desim.fleet.decide` building the plant's decisions;
- :mod:`desim.fleet.emulator`: the plant's robots as VDA 5050 AGVs;
- :mod:`desim.fleet.loopback`: both wired together in one process, without a broker;
- :mod:`desim.fleet.bus` (paho-mqtt 2.x), :mod:`desim.fleet.brokers` (private Mosquitto or
  amqtt) and :mod:`desim.fleet.cli` (``python -m desim.fleet master|emulate|demo``): the network
  at the edge.
"""
