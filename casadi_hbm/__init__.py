"""casadi_hbm: multi-harmonic balance of structures with dry-friction contacts on CasADi."""
from ._threads import blas_threads, set_blas_threads
from .harmonics import HarmonicLayout, parse_harmonics
from .system import Contact, CubicSpring, Forcing, MechanicalSystem, contact_patch
from .laws import ContactLaw, Jenkins, get_law, register_law
from .contact_laws import Friction2D, Friction3D
from .microslip import (Iwan4, Unilateral, iwan4_backbone, iwan4_dissipation,
                        iwan4_distribution, iwan4_law, iwan4_sliders)
from .friction import jenkins_aft, jenkins_time
from .protocol import Residual
from .residual import HBMResidual
from .condense import CondensedResidual, condense
from .solve import solve_at
from .results import Branch, Peak
from .records import (Measure, Record, contact_status, harmonic_amplitudes, hysteresis,
                      max_amplitude, measure)
from .continuation import (ArcLengthLagrange, ContinuationOptions, FRFProblem,
                           HermitePredictor, IterationStepRule, PseudoArclength,
                           SecantPredictor, TangentPredictor, Tracer, check_frequency_range,
                           linear_modes, natural_frequencies_hz, trace_frf)
from .nma import (Backbone, BackboneInterrupted, BackboneOptions, BackboneTruncation,
                  CondensedEPMC, EPMCResidual, backbone, backbone_truncation)
from .peaks import refine_peak
from .bladed_disk import BladedDisk
from .mistuning import blade_amplitudes, magnification_factor, worst_blade
from .study import (Case, StudyResult, case_grid, case_id, load_grid, read_table, run_case,
                    run_study, summarize)
from .timesim import TimeOptions, TimeResult, compare, integrate
from .timesim import DecayAnalysis, FreeDecay, compare_backbone, decay_analysis, free_decay
from .stability import (HillSpectrum, StabilityEvent, floquet_exponents, folds, hill_exponents,
                        is_stable, stability_events, stability_record)
from .design import DesignResult, RobustDesignResult, optimal_design, robust_design
from .optimize import (OptimalLoadResult, PeakSensitivity, RobustLoadResult, optimal_load,
                       peak_sensitivity, robust_load)

__all__ = ["HarmonicLayout", "parse_harmonics", "Contact", "contact_patch", "CubicSpring",
           "Forcing", "MechanicalSystem", "ContactLaw", "Jenkins", "Friction2D", "Friction3D",
           "register_law", "get_law", "jenkins_aft", "jenkins_time",
           "Unilateral", "Iwan4", "iwan4_law", "iwan4_sliders", "iwan4_distribution",
           "iwan4_backbone", "iwan4_dissipation",
           "Residual", "HBMResidual", "CondensedResidual", "condense", "solve_at", "Branch",
           "Peak", "Record", "Measure", "measure", "max_amplitude",
           "harmonic_amplitudes", "hysteresis", "contact_status", "ContinuationOptions", "IterationStepRule",
           "HermitePredictor", "SecantPredictor", "TangentPredictor", "Tracer", "trace_frf", "check_frequency_range",
           "FRFProblem", "PseudoArclength", "ArcLengthLagrange", "refine_peak",
           "natural_frequencies_hz", "linear_modes", "BladedDisk",
           "EPMCResidual", "CondensedEPMC", "backbone", "Backbone", "BackboneOptions", "BackboneInterrupted",
           "backbone_truncation", "BackboneTruncation",
           "optimal_design", "robust_design", "DesignResult", "RobustDesignResult",
           "optimal_load", "robust_load", "peak_sensitivity", "OptimalLoadResult",
           "RobustLoadResult", "PeakSensitivity", "TimeOptions", "TimeResult", "compare",
           "integrate", "free_decay", "FreeDecay", "decay_analysis", "DecayAnalysis",
           "compare_backbone",
           "floquet_exponents", "folds", "is_stable", "stability_record",
           "hill_exponents", "HillSpectrum", "stability_events", "StabilityEvent",
           "blade_amplitudes", "magnification_factor", "worst_blade", "Case", "StudyResult",
           "case_grid", "case_id", "load_grid", "read_table", "run_case", "run_study",
           "summarize", "blas_threads", "set_blas_threads"]
from .modal import (ModalDesignResult, SynthesisPeak, SynthesisResult,  # noqa: E402
                    modal_optimal_load, synthesize)

__all__ += ["synthesize", "SynthesisResult", "SynthesisPeak", "modal_optimal_load",
            "ModalDesignResult"]
__version__ = "0.1.0"
