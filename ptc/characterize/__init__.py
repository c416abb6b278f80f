"""The flows that sequence the stages and open the inputs: a burst, an EMVA 1288 or raw series, dark/flat/bias sets, handheld bursts."""
