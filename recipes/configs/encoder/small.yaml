# The small encoder (the CPU default, trained from scratch): SmallEncoderConfig fields (docs/backbone.md), set with
# a plus, e.g. `+encoder.text_encoder=gru +encoder.state_token=joint`; cameras, image size and the state sizes come
# from the demo store.
type: small
