"""frtc data pipeline: conversion, latent cache, delay sampler, simulation."""
