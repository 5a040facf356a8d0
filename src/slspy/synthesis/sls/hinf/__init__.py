"""H-infinity synthesis: one reduction (:mod:`.reduction`) and the paths that solve the reduced problem.

======================  =========================================================================
module                  concern
======================  =========================================================================
``peaks``               the exact norm of an FIR map and its peaks (every path's upper bound)
``certificate``         the block Toeplitz dual bounds (every path's lower bound; the row-side one by columns)
``reduction``           :class:`HInfReduction`: accepts / apply (eliminate, sample) / invert
``lmi``                 the bounded-real LMI of the reduced problem (SCS data, Clarabel solve)
``mirror``              the plant's mirror symmetry and the half-size problem it gives
``barrier``             the concave Toeplitz dual and its derivatives
``modal``               ``"hinf-modal"``: one scalar LMI per mode of a decoupled plant
``fast``                ``"scs-hinf-certified"``: the reduced LMI on SCS with a certificate
``dual_barrier``        ``"hinf-dual-barrier"``: a barrier method on the Toeplitz dual
``primal_dual``         ``"hinf-primal-dual"``: a primal-dual interior-point method on it
``cutting``             ``"cvxpy-hinf-cuts"``: frequency-sampled cutting planes
``smoothing``           the smoothed norm on a frequency grid, its gradient and dual weights (the bracket's)
``bracket``             :func:`~slspy.synthesis.sls.hinf.bracket.hinf_bracket`, a workflow on top (not
                        imported here: it builds SLS problems itself)
======================  =========================================================================

The import order is one way, top to bottom of this table (``tests/synthesis/hinf/test_hinf_package.py``).
"""

from slspy.synthesis.sls.hinf.certificate import toeplitz_dual_bound
from slspy.synthesis.sls.hinf.cutting import HInfCuttingPlanePath
from slspy.synthesis.sls.hinf.dual_barrier import HInfDualBarrierPath
from slspy.synthesis.sls.hinf.fast import HInfCertifiedPath
from slspy.synthesis.sls.hinf.lmi import solve_fir_hinf_lmi
from slspy.synthesis.sls.hinf.mirror import mirror_symmetry
from slspy.synthesis.sls.hinf.modal import HInfModalPath, scalar_mode_map
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
from slspy.synthesis.sls.hinf.primal_dual import HInfPrimalDualPath
from slspy.synthesis.sls.hinf.reduction import HInfReduction, ReducedHInf, affine_null_space

__all__ = ["HInfReduction", "ReducedHInf", "HInfModalPath", "HInfCertifiedPath", "HInfDualBarrierPath",
           "HInfPrimalDualPath", "HInfCuttingPlanePath", "fir_hinf_peaks", "toeplitz_dual_bound",
           "affine_null_space", "solve_fir_hinf_lmi", "scalar_mode_map", "mirror_symmetry"]
