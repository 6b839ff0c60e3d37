"""The paper's studies and their figures: one module per section or study.

A study computes what a notebook presents (runs, evaluations, tables) from the library below
it (:mod:`drift.pilco`, :mod:`drift.algorithm1`, the domains, the vehicle, the lab); drawing
modules only draw. No library module imports a study; a study imports no tool
(:mod:`drift.tools`). The rule is checked by ``tests/test_layout.py``.

================================================  ==================================================
paper                                             module
================================================  ==================================================
§IV, the framework (Fig 1)                        :mod:`drift.studies.framework` (drawing only)
§V-A, the 1-D domain (Fig 4, the seed table)      :mod:`drift.studies.oned`; drawing:
                                                  :mod:`drift.studies.oned_figures`
§V-B, the car in Σs/Σc (Figs 6, 7)                :mod:`drift.studies.car_sim`
§V-B, Algorithm 1 on the car, Σrw (Figs 1, 8, 9)  :mod:`drift.studies.car_rw`
counter-steering, as §V-B describes it            :mod:`drift.studies.car_metrics`
the car figures (Figs 6, 7, 8, 9)                 :mod:`drift.studies.car_figures` (drawing only)
the lab closing the loop: its model of Σrw as Σc  :mod:`drift.studies.lab_loop`
================================================  ==================================================
"""
