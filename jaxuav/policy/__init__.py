"""`jaxuav.Policy`: a trained actor (`actor`), where it comes from and goes to (`files`), and
two conditioned policies flown as one (`compose`)."""

from jaxuav.policy.actor import Policy
from jaxuav.policy.compose import split_by_weight
from jaxuav.policy.files import POLICY_FILE, POLICY_FORMAT, PolicyLoadError

__all__ = ["Policy", "PolicyLoadError", "POLICY_FILE", "POLICY_FORMAT", "split_by_weight"]
