"""How an estimate is judged: the velocity metrics, the predictions table, the dead-reckoning drift and the drift
score over noise draws, and the figures of them."""
