"""A PD controller core for the EMV testbench: a template to copy."""

from emv_pd_controller.core import PDController

__all__ = ['PDController']
