"""The paper's study as a pipeline, one stage per module (data flows down the list):

1. `config` — `StudyConfig`: every setting, defaults from the paper's baseline
   (`lumio.BASELINE`).
2. `plan` — `plan_arc`: on the reference, fixed: the propagated arc, the radiometric schedule
   (`stations.build_schedule`), the occultation events of the V < 6 stars
   (`occultation.find_events`) and the camera rules (`visibility.event_visibility`).
3. `jacobians` — `arc_jacobians`: autodiff only, `jax.jacfwd` in three compiled programs
   (one solve of the variational equations for the dynamical parameters; range and Doppler
   rows with the radiometric parameters on the same reference; event times by the implicit
   function theorem), in calls of fixed size so that `compile_ahead` compiles them while the
   plans are made, the rows then padded to a shared `ArcPadding`.
   An `ArcJacobians` holds no sigma.
4. `covariance` — `analyse_arc`, `budget_arc`, `arc_sensitivity`: the configuration's
   parameter set and noise meet the Jacobians (`estimation.covariance_analysis`,
   `estimation.ArcSensitivity`); sweeps are `estimation.sweep_arc` over stored Jacobians. With
   ``timing_model="lightcurve"`` each event's noise comes from `timing` (`event_timing_sigmas`,
   computed with the Jacobians: `ArcJacobians.event_sigma_s`).
5. `localisation` — `localise_arc`: where on the Moon an impact flash is placed and how well,
   over the dark part of the visible hemisphere, from each scenario's mapped consider position
   covariance and LUMIO-Cam's pointing error (`lumiojax.localisation.surface_covariance`).
6. `sequential` — `autonomous_arc`: the autonomous scenario (the sequential filter of
   `estimation.sequential` on the occultation times alone after the radiometric-only batch
   solution at the cycle start; ``StudyConfig(autonomous=True)``); `linearised_arc` (the arc's
   rows with the state partials at their epochs, for any sequential run).
7. `run` — `prepare_study` (the set-up the CLI, experiments and benchmarks share),
   `plan_cycles`, `run_study` (every cycle, Tables 4 and 5, media variants, files), with
   `report` (tables, comparison with the paper) and `figures` (PNG; imported where figures are
   written, so `import lumiojax.study` does not load matplotlib) beside it.
"""

from ..estimation.jacobians import OCCULTATION as OCCULTATION
from ..estimation.sensitivity import (
    METHODS as METHODS,
    ArcSensitivity as ArcSensitivity,
    sweep_arc as sweep_arc,
)
from ..visibility import REASONS as VISIBILITY_REASONS
from . import (
    config as config,
    covariance as covariance,
    jacobians as jacobians,
    localisation as localisation,
    plan as plan,
    report as report,
    run as run,
    sequential as sequential,
    timing as timing,
)
from .config import DOPPLER_MEDIA as DOPPLER_MEDIA, StudyConfig as StudyConfig
from .covariance import (
    analyse_arc as analyse_arc,
    arc_noise as arc_noise,
    arc_parameters as arc_parameters,
    arc_sensitivity as arc_sensitivity,
    budget_arc as budget_arc,
    consider_crossings as consider_crossings,
)
from .jacobians import (
    ArcJacobians as ArcJacobians,
    ArcPadding as ArcPadding,
    arc_jacobians as arc_jacobians,
    mapping_grid as mapping_grid,
    with_media as with_media,
)
from .localisation import ArcLocalisation as ArcLocalisation, localise_arc as localise_arc
from .plan import ArcPlan as ArcPlan, plan_arc as plan_arc
from .run import (
    MEDIA_VARIANTS as MEDIA_VARIANTS,
    NOISE_SWEEP_S as NOISE_SWEEP_S,
    SHAPE_SWEEP_KM as SHAPE_SWEEP_KM,
    VARIANTS as VARIANTS,
    StudySetup as StudySetup,
    choose_quick_cycles as choose_quick_cycles,
    plan_cycles as plan_cycles,
    prepare_study as prepare_study,
    run_study as run_study,
)

__all__ = ["StudyConfig", "ArcPlan", "ArcJacobians", "ArcPadding", "plan_arc", "arc_jacobians",
           "analyse_arc", "budget_arc", "arc_parameters", "arc_noise", "arc_sensitivity",
           "sweep_arc", "ArcSensitivity", "with_media", "MEDIA_VARIANTS", "StudySetup",
           "prepare_study", "plan_cycles", "run_study", "choose_quick_cycles",
           "consider_crossings", "VISIBILITY_REASONS", "OCCULTATION", "METHODS", "DOPPLER_MEDIA",
           "localise_arc", "ArcLocalisation"]
