from ._delan import Robot as Robot

__all__ = ["Robot"]
