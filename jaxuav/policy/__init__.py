"""`jaxuav.Policy`: a trained actor (`actor`) and where it comes from and goes to (`files`)."""

from jaxuav.policy.actor import Policy
from jaxuav.policy.files import POLICY_FILE, POLICY_FORMAT, PolicyLoadError

__all__ = ["Policy", "PolicyLoadError", "POLICY_FILE", "POLICY_FORMAT"]
