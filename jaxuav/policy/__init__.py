"""`jaxuav.Policy`: a trained actor (`actor`), where it comes from and goes to (`files`), and
conditioned policies trained apart flown as one (`compose`)."""

from jaxuav.policy.actor import Policy
from jaxuav.policy.compose import compose_by_regions
from jaxuav.policy.files import POLICY_FILE, POLICY_FORMAT, PolicyLoadError

__all__ = ["Policy", "PolicyLoadError", "POLICY_FILE", "POLICY_FORMAT", "compose_by_regions"]
