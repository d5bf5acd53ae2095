"""The fleet bus: VDA 5050 2.0 master control and an emulated fleet over MQTT.

An adapter of the plant and its twin (DESIGN.md): :mod:`desim.fleet.messages` (pydantic models
of the messages), :mod:`desim.fleet.schema` (the official JSON schemas), :mod:`desim.fleet.master`
(the master control's state logic: a twin of the fleet fed by state messages, dispatching
orders), :mod:`desim.fleet.emulator` (the plant's robots as VDA 5050 AGVs) and
:mod:`desim.fleet.bus` (the MQTT edge, paho-mqtt 2.x). Everything except ``bus`` works without
a broker: the cores take messages in and give messages out.
"""
