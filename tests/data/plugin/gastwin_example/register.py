"""The module form of a plugin: importing it registers its policies."""

from desim.policy import register_policy
from gastwin_example.alloc import FirstValid


@register_policy("modulealloc", "FirstValid, registered by a module on import")
def _make(scenario):
    return FirstValid(scenario)
