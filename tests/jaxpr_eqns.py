"""``eqns(jaxpr)``: every equation of a (closed) jaxpr and of the jaxprs nested in it (scan,
cond, pjit, custom-vjp bodies), in order; the tests that check which dtypes or shapes an
operation runs with walk programs through it."""

from jax.extend import core as jcore


def eqns(jaxpr):
    for eqn in getattr(jaxpr, "jaxpr", jaxpr).eqns:
        yield eqn
        for sub in jcore.jaxprs_in_params(eqn.params):
            yield from eqns(sub)
