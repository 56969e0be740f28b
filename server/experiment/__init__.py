"""The simulated BlenDAgger vs HG-DAgger study: ``blendagger experiment``.

scripted demos -> base policy -> per method, R rounds of (collect through the server's control
loop with the simulated operator -> IWR fine-tune from the base checkpoint -> recalibrate kNN ->
evaluate autonomously) -> analysis and report. Torch is imported only inside the steps that
train or run the policy.
"""
