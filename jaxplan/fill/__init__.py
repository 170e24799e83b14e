"""The wound fill as stages (lengths in mm); :mod:`jaxplan.fill.plan` runs them in order.

select → params → region/batch → seeds (on the field) → passes → strokes → result.
The package imports nothing itself, so that any stage can be imported alone.
"""
