"""The sampling schedule shared by the Markov-chain force sources (snooker, general flat)."""


def iter_chain_samples(chain, n_samples, thin, burn_in, reproject_every):
    """Yield `chain.network()` `n_samples` times, `thin` sweeps apart, after `burn_in` sweeps.

    `chain` has sweep(k), reproject() and network(); reproject() runs every `reproject_every`
    sweeps (0: never) to remove round-off drift. Arguments are validated by the caller.
    """
    chain.sweep(burn_in)
    since = 0
    for _ in range(n_samples):
        chain.sweep(thin)
        since += thin
        if reproject_every and since >= reproject_every:
            chain.reproject()
            since = 0
        yield chain.network()
